"""Distributions of flow times ``t in (0, 1)`` for training, and the MeanFlow ``(r, t)`` pair scheme."""

from __future__ import annotations

import abc
import math
import numbers

import torch
from torch import Tensor

from dm1.utils.checks import check_range, check_real

__all__ = ["LogitNormal", "TimeSampler", "Uniform", "as_time_sampler", "sample_interval"]


class TimeSampler(abc.ABC):
    """Draws ``n`` times in ``(0, 1)``: ``sampler(n, device=..., generator=...) -> Tensor [n]``."""

    @abc.abstractmethod
    def __call__(self, n: int, *, device=None, generator: torch.Generator | None = None) -> Tensor:
        """``n`` i.i.d. times, shape ``[n]``."""


class Uniform(TimeSampler):
    """``t ~ U(0, 1)``."""

    def __call__(self, n: int, *, device=None, generator: torch.Generator | None = None) -> Tensor:
        return torch.rand(n, device=device, generator=generator)

    def __repr__(self) -> str:
        return "Uniform()"


class LogitNormal(TimeSampler):
    """``t = sigmoid(xi)``, ``xi ~ N(mean, std^2)``; DM1 uses ``mean=-0.4, std=1.0``."""

    def __init__(self, mean: float = -0.4, std: float = 1.0) -> None:
        if isinstance(mean, bool) or not isinstance(mean, numbers.Real) or not math.isfinite(mean):
            raise ValueError(f"mean must be a finite real number, got {mean!r}")
        self.mean = float(mean)
        self.std = check_real("std", std, positive=True)

    def __call__(self, n: int, *, device=None, generator: torch.Generator | None = None) -> Tensor:
        return torch.sigmoid(self.mean + self.std * torch.randn(n, device=device, generator=generator))

    def __repr__(self) -> str:
        return f"LogitNormal(mean={self.mean}, std={self.std})"


def sample_interval(
    sampler: TimeSampler, n: int, flow_ratio: float, *, device=None, generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor]:
    """MeanFlow's ``(r, t)`` pairs with ``0 < r <= t < 1``, each of shape ``[n]``.

    Two independent draws; ``t`` is the larger, ``r`` the smaller. Then exactly ``round(flow_ratio * n)``
    samples get ``r = t`` (instantaneous velocity, plain flow matching): the first ones. The pairs are
    i.i.d., so which rows get ``r = t`` changes nothing in distribution; the first ones leave the
    ``r < t`` rows as one contiguous block, which MeanFlow's target reads as a view (no gather, no
    scatter).
    """
    check_range("flow_ratio", flow_ratio, low=0, high=1)
    pair = torch.stack([sampler(n, device=device, generator=generator) for _ in range(2)])
    t, r = pair.max(0).values, pair.min(0).values
    n_equal = round(flow_ratio * n)
    return torch.cat([t[:n_equal], r[n_equal:]]), t


def as_time_sampler(value: TimeSampler | str | None, default: TimeSampler) -> TimeSampler:
    """A :class:`TimeSampler` from an objective's ``time_sampler`` option: a sampler, ``None`` (the
    objective's ``default``), or a plain string, as recipes store options: ``"uniform"`` or
    ``"logit_normal:MEAN,STD"`` (e.g. ``"logit_normal:-0.4,1.0"``, DM1's)."""
    if value is None:
        return default
    if isinstance(value, TimeSampler):
        return value
    if isinstance(value, str):
        name, _, args = value.partition(":")
        try:
            if name == "uniform" and not args:
                return Uniform()
            if name == "logit_normal":
                mean, std = (float(x) for x in args.split(","))
                return LogitNormal(mean, std)
        except ValueError:
            pass
    raise ValueError(
        f"time_sampler must be a TimeSampler, 'uniform' or 'logit_normal:MEAN,STD' (STD > 0), got {value!r}"
    )
