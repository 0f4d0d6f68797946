"""The DDPM forward process of Diffusion Policy (Chi et al. 2023), in dm1's time convention.

A chain of ``T`` noise levels (``diffusion_steps``, 100 in Diffusion Policy) with cumulative signal
fractions ``abar_k`` (``k = 0 .. T-1``, ``abar`` falling with ``k``):

    x_k = sqrt(abar_k) a + sqrt(1 - abar_k) eps.

A network sees the level as the flow time ``t = (k + 1) / T`` in ``(0, 1]`` (noise at ``t = 1``, as on
the linear path of :mod:`dm1.paths.linear`) and, as ReFlow's instantaneous velocity does, ``r = t``; it
predicts ``eps`` (Diffusion Policy's ``prediction_type="epsilon"``). ``docs/conventions.md`` has the
mapping and the samplers' spacing of the levels.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from dm1.utils.checks import check_range

__all__ = ["BETA_SCHEDULES", "DiffusionSchedule"]


def _squaredcos_cap_v2(steps: int) -> Tensor:
    """Nichol & Dhariwal's cosine schedule (Diffusion Policy's ``squaredcos_cap_v2``): ``beta_k = 1 -
    f((k + 1) / T) / f(k / T)`` with ``f(s) = cos((s + 0.008) / 1.008 * pi / 2) ** 2``, capped at 0.999."""
    s = torch.arange(steps + 1, dtype=torch.float64) / steps
    f = torch.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
    return (1 - f[1:] / f[:-1]).clamp(max=0.999)


def _linear(steps: int) -> Tensor:
    """DDPM's linear betas from 1e-4 to 0.02."""
    return torch.linspace(1e-4, 0.02, steps, dtype=torch.float64)


#: ``beta_schedule`` name -> ``betas [T]`` (float64)
BETA_SCHEDULES = {"squaredcos_cap_v2": _squaredcos_cap_v2, "linear": _linear}


class DiffusionSchedule(nn.Module):
    """The noise levels of a DDPM chain; buffers, so they follow the module's device.

    Args:
        diffusion_steps: ``T``, the levels trained on. Defaults to ``100`` (Diffusion Policy's).
        beta_schedule: a key of :data:`BETA_SCHEDULES`. Defaults to ``"squaredcos_cap_v2"``.

    Attributes:
        alphas_cumprod: ``abar_k`` ``[T]`` (float32).
    """

    def __init__(self, diffusion_steps: int = 100, beta_schedule: str = "squaredcos_cap_v2") -> None:
        super().__init__()
        check_range("diffusion_steps", diffusion_steps, low=1, integer=True)
        if beta_schedule not in BETA_SCHEDULES:
            raise ValueError(f"beta_schedule must be one of {sorted(BETA_SCHEDULES)}, got {beta_schedule!r}")
        self.diffusion_steps = diffusion_steps
        self.beta_schedule = beta_schedule
        betas = BETA_SCHEDULES[beta_schedule](diffusion_steps)
        self.register_buffer("alphas_cumprod", torch.cumprod(1 - betas, 0).float(), persistent=False)

    def time_of(self, level: Tensor) -> Tensor:
        """The network's time ``t = (k + 1) / T`` of integer levels ``k`` (any shape; float)."""
        return (level.to(self.alphas_cumprod.dtype) + 1) / self.diffusion_steps

    def signal(self, level: Tensor) -> Tensor:
        """``abar_k`` of integer levels ``k``; ``k = -1`` (past the last step: clean data) gives 1."""
        padded = torch.cat([self.alphas_cumprod, self.alphas_cumprod.new_ones(1)])
        return padded[level]  # index -1 is the appended 1

    def add_noise(self, action: Tensor, noise: Tensor, level: Tensor) -> Tensor:
        """``x_k = sqrt(abar_k) a + sqrt(1 - abar_k) eps`` for ``action``, ``noise`` ``[B, ...]`` and
        levels ``[B]``."""
        abar = self.signal(level).to(action.dtype).reshape(-1, *([1] * (action.ndim - 1)))
        return abar.sqrt() * action + (1 - abar).sqrt() * noise

    def sampling_levels(self, nfe: int) -> list[int]:
        """The ``nfe`` levels a sampler visits, from the noisiest: ``T - 1`` first, then evenly spaced
        ("trailing" spacing, so that one step starts from pure noise); ``nfe = T`` is the whole chain."""
        check_range("nfe", nfe, low=1, high=self.diffusion_steps, high_name="diffusion_steps")
        stride = self.diffusion_steps / nfe
        return [round(self.diffusion_steps - i * stride) - 1 for i in range(nfe)]

    def extra_repr(self) -> str:
        return f"diffusion_steps={self.diffusion_steps}, beta_schedule={self.beta_schedule!r}"
