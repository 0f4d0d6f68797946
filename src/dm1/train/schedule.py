"""Learning-rate schedule: linear warmup then cosine decay to a floor."""

from __future__ import annotations

import math

import torch

__all__ = ["warmup_cosine"]


def warmup_cosine(
    optimizer: torch.optim.Optimizer, total_steps: int, warmup_steps: int = 100, min_lr_ratio: float = 0.1
) -> torch.optim.lr_scheduler.LambdaLR:
    """``lr(step) = lr0 * step / warmup`` for the first ``warmup_steps``, then a cosine from ``lr0`` down to
    ``min_lr_ratio * lr0`` at ``total_steps``."""
    if total_steps < 1 or warmup_steps < 0 or not 0 <= min_lr_ratio <= 1:
        raise ValueError(
            f"bad schedule: total={total_steps}, warmup={warmup_steps}, min_lr_ratio={min_lr_ratio}"
        )

    def factor(step: int) -> float:
        if step < warmup_steps:
            return (step + 1) / warmup_steps
        progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
        return min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
