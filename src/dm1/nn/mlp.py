"""Residual MLP trunk."""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["ACTIVATIONS", "ResidualMLP", "make_activation"]

#: activation name -> class (``ResidualMLP(activation=...)``)
ACTIVATIONS: dict[str, type[nn.Module]] = {"mish": nn.Mish, "silu": nn.SiLU}


def make_activation(name: str) -> nn.Module:
    """A new activation module for a key of :data:`ACTIVATIONS`."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choose from {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]()


def _pre(width: int, activation: str, layer_norm: bool) -> list[nn.Module]:
    """``[LayerNorm,] act``: what precedes every linear layer that reads the residual stream."""
    return [*([nn.LayerNorm(width)] if layer_norm else []), make_activation(activation)]


class ResidualBlock(nn.Module):
    """``h + W2 act(W1 pre(h))`` at constant width; ``pre`` is ``[LayerNorm,] act``."""

    def __init__(self, width: int, activation: str = "mish", layer_norm: bool = False) -> None:
        super().__init__()
        self.body = nn.Sequential(
            *_pre(width, activation, layer_norm),
            nn.Linear(width, width),
            make_activation(activation),
            nn.Linear(width, width),
        )

    def forward(self, h: Tensor) -> Tensor:
        return h + self.body(h)


class ResidualMLP(nn.Module):
    """``[B, in_dim] -> [B, out_dim]``: input projection, ``depth`` residual blocks, output projection.

    ``layer_norm=True`` makes every block pre-norm (``h + W2 act(W1 act(LN(h)))``) and puts a final
    LayerNorm before the output head (``W_out act(LN(h))``), the transformer-style trunk; ``False`` is
    DM1's plain residual MLP (``h + W2 act(W1 act(h))``, head ``W_out act(h)``).

    Args:
        in_dim, out_dim: feature sizes.
        width: hidden width. Defaults to ``256``.
        depth: number of residual blocks. Defaults to ``3``.
        activation: a key of :data:`ACTIVATIONS`. Defaults to ``"silu"``.
        layer_norm: pre-norm blocks and a final norm. Defaults to ``True``.
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        width: int = 256,
        depth: int = 3,
        activation: str = "silu",
        layer_norm: bool = True,
    ) -> None:
        super().__init__()
        if width < 1 or depth < 0:
            raise ValueError(f"need width >= 1 and depth >= 0, got {width}, {depth}")
        self.input = nn.Linear(in_dim, width)
        self.blocks = nn.Sequential(*(ResidualBlock(width, activation, layer_norm) for _ in range(depth)))
        self.output = nn.Sequential(*_pre(width, activation, layer_norm), nn.Linear(width, out_dim))

    def forward(self, x: Tensor) -> Tensor:
        return self.output(self.blocks(self.input(x)))
