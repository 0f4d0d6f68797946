"""ShortCut flow: flow matching plus self-consistency across dyadic step sizes (Frans et al. 2024)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from dm1.losses.dispersion_hooks import Dispersion
from dm1.losses.flow_base import FlowLoss
from dm1.losses.time_sampling import TimeSampler, Uniform, as_time_sampler
from dm1.paths import conditional_velocity, interpolate
from dm1.utils.checks import check_range

__all__ = ["ShortCutLoss", "shortcut_target"]


def shortcut_target(velocity, x_t: Tensor, t: Tensor, d: Tensor) -> Tensor:
    """Self-consistency target for one step of size ``d`` from ``t`` down to ``t - d``.

    ``s1 = u(x_t, t - d/2, t)``, ``x_mid = x_t - d/2 s1``, ``s2 = u(x_mid, t - d, t - d/2)``;
    the target for ``u(x_t, t - d, t)`` is ``(s1 + s2) / 2``. ``velocity(x, r, t)`` is the network;
    ``t`` and ``d`` have shape ``[B]``. Computed without gradient.
    """
    with torch.no_grad():
        half = d / 2
        s1 = velocity(x_t, t - half, t)
        x_mid = x_t - half.reshape(-1, *([1] * (x_t.ndim - 1))) * s1
        s2 = velocity(x_mid, t - d, t - half)
        return (s1 + s2) / 2


class ShortCutLoss(FlowLoss):
    r"""ShortCut model objective.

    The network ``u(x_t, r, t, o)`` with ``d = t - r`` is ShortCut's ``s(x_t, t, d)``. A fraction
    ``1 - bootstrap_fraction`` of the batch gets flow matching (``d = 0``, target ``eps - a``, ``t`` from
    ``time_sampler``); the rest gets self-consistency: ``d = 2^{-k}`` with ``k`` uniform in
    ``{0, ..., log2(max_steps) - 1}`` (so the half step is at least ``1 / max_steps``), ``t`` uniform on the
    grid ``{d, 2d, ..., 1}``, target = mean of two half steps (:func:`shortcut_target`, no gradient).
    Both parts share one forward pass. Sample with :class:`~dm1.samplers.ShortCutSampler`.

    Args:
        velocity_net: see :class:`~dm1.losses.flow_base.FlowLoss`.

    Keyword Args:
        bootstrap_fraction: share of the batch with the self-consistency target. Defaults to ``0.25``.
        max_steps: finest step count (a power of two). Defaults to ``128``.
        time_sampler: distribution of ``t`` for the flow-matching part (or its name,
            :func:`~dm1.losses.time_sampling.as_time_sampler`). Defaults to ``Uniform()``.
        dispersion, action_bounds, reduction, observation_draws: see :class:`~dm1.losses.flow_base.FlowLoss`.

    Output keys: ``loss_shortcut``, optional dispersion terms, ``mse_flow``, ``mse_bootstrap``.
    """

    loss_name = "shortcut"
    default_sampler = "shortcut"

    def __init__(
        self,
        velocity_net: TensorDictModuleBase,
        *,
        bootstrap_fraction: float = 0.25,
        max_steps: int = 128,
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
        check_range("bootstrap_fraction", bootstrap_fraction, low=0, high=1)
        if max_steps < 2 or max_steps & (max_steps - 1):
            raise ValueError(f"max_steps must be a power of two >= 2, got {max_steps}")
        self.bootstrap_fraction = bootstrap_fraction
        self.max_steps = max_steps
        self.time_sampler = as_time_sampler(time_sampler, Uniform())

    def _bootstrap_times(self, n: int, device) -> tuple[Tensor, Tensor]:
        """``(t, d)`` of shape ``[n]``: dyadic ``d``, ``t`` on the grid of ``d``."""
        levels = int(math.log2(self.max_steps))
        d = 2.0 ** -torch.randint(0, levels, (n,), device=device).float()
        cells = torch.floor(torch.rand(n, device=device) / d).clamp_max(1 / d - 1)
        return (cells + 1) * d, d

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        action, mask = self._read_batch(tensordict)
        batch = action.shape[0]
        n_boot = round(self.bootstrap_fraction * batch)
        noise = torch.randn_like(action)
        t_flow = self.time_sampler(batch - n_boot, device=action.device)
        t_boot, d_boot = self._bootstrap_times(n_boot, action.device)
        t = torch.cat([t_boot, t_flow])
        r = torch.cat([t_boot - d_boot, t_flow])
        x_t = interpolate(action, noise, t)

        target_flow = conditional_velocity(action, noise)[n_boot:]
        if n_boot:
            boot_td = self._observations(tensordict, slice(0, n_boot))
            target_boot = shortcut_target(
                lambda x, r_, t_: self._velocity(boot_td, x, r_, t_), x_t[:n_boot], t_boot, d_boot
            )
            target = torch.cat([target_boot, target_flow])
        else:
            target = target_flow
        with self._capture() as features:
            u = self._velocity(tensordict, x_t, r, t)
        per_sample = self._per_sample_sq_error(u, target, mask)
        nan = per_sample.new_full((), float("nan"))
        return self._output(
            per_sample,
            features,
            mse_bootstrap=per_sample[:n_boot].mean() if n_boot else nan,
            mse_flow=per_sample[n_boot:].mean() if n_boot < batch else nan,
        )
