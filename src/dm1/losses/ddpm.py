"""DDPM noise prediction (Ho et al. 2020), the objective of Diffusion Policy (Chi et al. 2023)."""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from dm1.losses.dispersion_hooks import Dispersion
from dm1.losses.flow_base import FlowLoss
from dm1.paths import DiffusionSchedule

__all__ = ["DDPMLoss"]


class DDPMLoss(FlowLoss):
    r"""Denoising diffusion: regress the noise of a noised action chunk.

    .. math:: \mathcal{L} = \mathbb{E}_{a, \epsilon, k} \| \epsilon_\theta(x_k, t_k, t_k, o) - \epsilon \|^2,
              \qquad x_k = \sqrt{\bar\alpha_k} a + \sqrt{1 - \bar\alpha_k} \epsilon,

    with the level ``k`` uniform in ``{0, ..., T-1}`` and ``t_k = (k + 1) / T``
    (:class:`~dm1.paths.DiffusionSchedule`). The network is any dm1 velocity network (the same keys as
    the flow objectives: ``x_t``, ``r = t``, ``t`` in, ``velocity`` out); its output is read as the
    predicted noise ``eps``. Sample with :class:`~dm1.samplers.DDPMSampler` (the whole chain, ``T`` NFE)
    or :class:`~dm1.samplers.DDIMSampler` (any NFE); both take the schedule's options
    (:meth:`sampler_options`).

    Args:
        velocity_net: see :class:`~dm1.losses.flow_base.FlowLoss`.

    Keyword Args:
        diffusion_steps: ``T``, the chain's levels. Defaults to ``100`` (Diffusion Policy's).
        beta_schedule: a key of :data:`~dm1.paths.BETA_SCHEDULES`. Defaults to ``"squaredcos_cap_v2"``
            (Diffusion Policy's).
        dispersion, action_bounds, reduction, observation_draws: see :class:`~dm1.losses.flow_base.FlowLoss`.

    The input key ``given_t`` (optional) gives the levels as their times ``t_k``.

    Output keys: ``loss_ddpm``, ``loss_dispersive`` (with dispersion), ``dispersive_<layer>``, ``mse``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dm1.nn import FlowVelocityNet, MLPObsEncoder
        >>> loss = DDPMLoss(FlowVelocityNet((4, 2), MLPObsEncoder(obs_dim=3), width=32, depth=1))
        >>> td = TensorDict({"observation": torch.randn(8, 1, 3), "action": torch.rand(8, 4, 2)}, [8])
        >>> loss(td)["loss_ddpm"].backward()
    """

    loss_name = "ddpm"
    default_sampler = "ddpm"

    def __init__(
        self,
        velocity_net: TensorDictModuleBase,
        *,
        diffusion_steps: int = 100,
        beta_schedule: str = "squaredcos_cap_v2",
        dispersion: Dispersion | Sequence[Dispersion] | None = None,
        action_bounds: tuple[float, float] | None = (-1.0, 1.0),
        reduction: str = "mean",
        observation_draws: int = 1,
    ) -> None:
        super().__init__(
            velocity_net,
            dispersion=dispersion,
            action_bounds=action_bounds,
            reduction=reduction,
            observation_draws=observation_draws,
        )
        self.schedule = DiffusionSchedule(diffusion_steps, beta_schedule)

    @classmethod
    def sampler_options(cls, options: Mapping[str, object]) -> dict[str, object]:
        """The schedule the samplers must share with training: ``diffusion_steps`` and ``beta_schedule``
        of ``options`` (the objective's keyword options), with their defaults."""
        params = inspect.signature(cls).parameters
        return {
            name: options.get(name, params[name].default) for name in ("diffusion_steps", "beta_schedule")
        }

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        action, mask = self._read_batch(tensordict)
        steps = self.schedule.diffusion_steps
        noise = self._given(tensordict, "given_noise", lambda: torch.randn_like(action))
        given_t = tensordict.get(self.tensor_keys.given_time, None)
        if given_t is None:
            level = torch.randint(0, steps, (action.shape[0],), device=action.device)
        else:
            level = (given_t * steps).round().long().sub(1).clamp(0, steps - 1)
        x_k = self.schedule.add_noise(action, noise, level)
        t = self.schedule.time_of(level).to(action.dtype)
        with self._capture() as features:
            predicted = self._velocity(tensordict, x_k, t, t)
        per_sample = self._per_sample_sq_error(predicted, noise, mask)
        return self._output(per_sample, features, mse=per_sample.mean())
