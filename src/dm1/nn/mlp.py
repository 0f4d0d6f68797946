"""Residual MLP trunk."""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["ResidualMLP"]


class ResidualBlock(nn.Module):
    """``h + W2 act(W1 act(h))`` at constant width."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Mish(), nn.Linear(width, width), nn.Mish(), nn.Linear(width, width))

    def forward(self, h: Tensor) -> Tensor:
        return h + self.body(h)


class ResidualMLP(nn.Module):
    """``[B, in_dim] -> [B, out_dim]``: input projection, ``depth`` residual blocks, output projection.

    Args:
        in_dim, out_dim: feature sizes.
        width: hidden width. Defaults to ``256``.
        depth: number of residual blocks. Defaults to ``3``.
    """

    def __init__(self, in_dim: int, out_dim: int, width: int = 256, depth: int = 3) -> None:
        super().__init__()
        if width < 1 or depth < 0:
            raise ValueError(f"need width >= 1 and depth >= 0, got {width}, {depth}")
        self.input = nn.Linear(in_dim, width)
        self.blocks = nn.Sequential(*(ResidualBlock(width) for _ in range(depth)))
        self.output = nn.Sequential(nn.Mish(), nn.Linear(width, out_dim))

    def forward(self, x: Tensor) -> Tensor:
        return self.output(self.blocks(self.input(x)))
