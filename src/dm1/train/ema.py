"""Exponential moving average of a module's parameters and buffers."""

from __future__ import annotations

import copy

import torch
from torch import nn

__all__ = ["EMA"]


class EMA(nn.Module):
    """Keeps ``shadow = decay * shadow + (1 - decay) * param`` after each :meth:`update`.

    ``ema.module`` is a frozen copy of the tracked module (in eval mode) to evaluate with. Buffers are
    copied as they are. Its ``state_dict`` is an ordinary module state dict.

    Args:
        module: the module being trained.
        decay: Defaults to ``0.995`` (DM1).
    """

    def __init__(self, module: nn.Module, decay: float = 0.995) -> None:
        super().__init__()
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"decay must be in [0, 1), got {decay}")
        self.decay = decay
        self.module = copy.deepcopy(module).eval().requires_grad_(False)

    @torch.no_grad()
    def update(self, module: nn.Module) -> None:
        for shadow, param in zip(self.module.parameters(), module.parameters(), strict=True):
            shadow.lerp_(param.detach(), 1.0 - self.decay)
        for shadow, buf in zip(self.module.buffers(), module.buffers(), strict=True):
            shadow.copy_(buf)

    def train(self, mode: bool = True) -> EMA:
        """The averaged copy always stays in eval mode."""
        super().train(mode)
        self.module.eval()
        return self
