"""Exponential moving average of a module's parameters (``torch.optim.swa_utils.AveragedModel``)."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.optim.swa_utils import AveragedModel

from dm1.utils.checks import check_range

__all__ = ["EMA"]


class EMA(nn.Module):
    """``shadow <- d_n shadow + (1 - d_n) param`` at the ``n``-th :meth:`update` (``n = 1, 2, ...``).

    torch's :class:`~torch.optim.swa_utils.AveragedModel` does the bookkeeping: its first update copies
    the parameters (the average never contains the random initialisation) and it counts the updates;
    buffers are copied as they are. With ``warmup`` the decay grows as ``d_n = min(decay, (1 + n) /
    (10 + n))``, so a short run's average is not dominated by its first steps (at ``decay = 0.999`` a
    plain EMA still gives the weights of its first 1000 steps a third of the mass after 1000 steps).
    With ``power`` the decay grows as ``d_n = min(decay, 1 - (n - 1) ** -power)`` instead (Diffusion
    Policy's EMA: ``power = 0.75``, ``decay = 0.9999``; 0.994 at step 1000, 0.999 at 10 000).

    ``ema.module`` is the averaged copy (frozen, always in eval mode) to evaluate with; its ``state_dict``
    is an ordinary module state dict. :attr:`updates` is the count to checkpoint with it.

    Args:
        module: the module being trained.
        decay: the decay ``d``. Defaults to ``0.999``.
        warmup: use the growing decay above. Defaults to ``True``.
        power: the power-law warm-up instead (``> 0``; ``None``: ``warmup``'s). Defaults to ``None``.
    """

    def __init__(
        self, module: nn.Module, decay: float = 0.999, warmup: bool = True, power: float | None = None
    ) -> None:
        super().__init__()
        check_range("decay", decay, low=0, high=1, high_inclusive=False)
        check_range("power", power, low=0, low_inclusive=False, none_ok=True)
        self.decay = decay
        self.warmup = warmup
        self.power = power
        self.averaged = AveragedModel(module, multi_avg_fn=self._lerp, use_buffers=False)
        self.averaged.requires_grad_(False).eval()

    @property
    def module(self) -> nn.Module:
        """The averaged copy of the tracked module."""
        return self.averaged.module

    @property
    def updates(self) -> int:
        """Number of :meth:`update` calls folded into the average."""
        return int(self.averaged.n_averaged)

    @updates.setter
    def updates(self, value: int) -> None:
        check_range("updates", value, low=0)
        self.averaged.n_averaged.fill_(value)

    def decay_at(self, n: int) -> float:
        """The decay applied at the ``n``-th update (``n >= 2``; the first one copies)."""
        if self.power is not None:
            return min(self.decay, 1.0 - (n - 1) ** -self.power)
        return min(self.decay, (1 + n) / (10 + n)) if self.warmup else self.decay

    def _lerp(self, averaged: list[Tensor], current: list[Tensor], num_averaged: Tensor) -> None:
        torch._foreach_lerp_(averaged, current, 1.0 - self.decay_at(int(num_averaged) + 1))

    @torch.no_grad()
    def update(self, module: nn.Module) -> None:
        self.averaged.update_parameters(module)

    def train(self, mode: bool = True) -> EMA:
        """The averaged copy always stays in eval mode."""
        super().train(mode)
        self.averaged.eval()
        return self
