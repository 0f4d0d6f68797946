"""ReFlow (1-rectified flow) matching on the linear path."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from dm1.losses.dispersion_hooks import Dispersion
from dm1.losses.flow_base import FlowLoss
from dm1.losses.time_sampling import TimeSampler, Uniform, as_time_sampler
from dm1.paths import conditional_velocity, interpolate

__all__ = ["ReFlowLoss"]


class ReFlowLoss(FlowLoss):
    r"""Rectified-flow matching (Liu et al. 2022).

    .. math:: \mathcal{L} = \mathbb{E}_{a, \epsilon, t} \| u_\theta(x_t, t, t, o) - (\epsilon - a) \|^2,
              \qquad x_t = (1 - t) a + t \epsilon

    The network is queried with ``r = t`` (instantaneous velocity), so the same network class serves
    ReFlow, ShortCut and MeanFlow; sample with :class:`~dm1.samplers.EulerSampler`.

    Args:
        velocity_net: see :class:`~dm1.losses.flow_base.FlowLoss`.

    Keyword Args:
        time_sampler: distribution of ``t`` (or its name, :func:`~dm1.losses.time_sampling.as_time_sampler`).
            Defaults to ``Uniform()``.
        dispersion, action_bounds, reduction, observation_draws: see :class:`~dm1.losses.flow_base.FlowLoss`.

    Output keys: ``loss_reflow``, ``loss_dispersive`` (with dispersion), ``dispersive_<layer>``, ``mse``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dm1.nn import FlowVelocityNet, MLPObsEncoder
        >>> net = FlowVelocityNet((4, 2), MLPObsEncoder(obs_dim=3), width=32, depth=1)
        >>> loss = ReFlowLoss(net)
        >>> td = TensorDict({"observation": torch.randn(8, 1, 3), "action": torch.rand(8, 4, 2)}, [8])
        >>> loss(td)["loss_reflow"].backward()
    """

    loss_name = "reflow"
    default_sampler = "euler"

    def __init__(
        self,
        velocity_net: TensorDictModuleBase,
        *,
        time_sampler: TimeSampler | str | None = None,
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
        self.time_sampler = as_time_sampler(time_sampler, Uniform())

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        action, mask = self._read_batch(tensordict)
        noise = self._given(tensordict, "given_noise", lambda: torch.randn_like(action))
        t = self._given(
            tensordict, "given_time", lambda: self.time_sampler(action.shape[0], device=action.device)
        )
        x_t = interpolate(action, noise, t)
        with self._capture() as features:
            u = self._velocity(tensordict, x_t, t, t)
        per_sample = self._per_sample_sq_error(u, conditional_velocity(action, noise), mask)
        return self._output(per_sample, features, mse=per_sample.mean())
