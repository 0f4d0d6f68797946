"""Time embeddings for flow times ``t, r in [0, 1]``."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from dm1.nn.mlp import make_activation
from dm1.utils.checks import check_range

__all__ = ["SinusoidalEmbedding", "TimeEmbedding"]


class SinusoidalEmbedding(nn.Module):
    """``[B]`` times -> ``[B, dim]`` features ``[sin(s t w_k), cos(s t w_k)]``, ``w_k = 10000^{-k/(dim/2)}``.

    Times are embedded on their raw ``[0, 1]`` scale (``scale=1``): the image-diffusion habit of
    ``scale=1000`` makes ``du/dt`` in the MeanFlow target very steep and noisy.

    Args:
        dim: even output dimension.
        scale: factor applied to ``t`` before embedding. Defaults to ``1.0``.
    """

    def __init__(self, dim: int, scale: float = 1.0) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"dim must be an even integer >= 2, got {dim}")
        half = dim // 2
        self.register_buffer("frequencies", torch.exp(-math.log(10000.0) * torch.arange(half) / half))
        self.scale = scale

    def forward(self, t: Tensor) -> Tensor:
        angles = self.scale * t.reshape(-1, 1).to(self.frequencies.dtype) * self.frequencies
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class TimeEmbedding(nn.Sequential):
    """``[B]`` times -> ``[B, dim]``: sinusoidal features, optionally followed by an MLP.

    ``hidden=None`` gives the sinusoidal features themselves (no parameters); an integer adds DM1's
    ``Linear(dim, hidden) -> act -> Linear(hidden, dim)``.

    Args:
        dim: even embedding size. Defaults to ``64``.
        hidden: hidden width of the MLP, or ``None`` for none. Defaults to ``None``.
        activation: the MLP's activation, a key of :data:`~dm1.nn.mlp.ACTIVATIONS` (``"mish"``, DM1's,
            or ``"silu"``, about half its cost on a CPU). Defaults to ``"mish"``.
        scale: factor on the times before the sinusoidal features (:class:`SinusoidalEmbedding`).
            Defaults to ``1.0``.
    """

    def __init__(
        self, dim: int = 64, hidden: int | None = None, activation: str = "mish", scale: float = 1.0
    ) -> None:
        check_range("hidden", hidden, low=1, none_ok=True)
        act = make_activation(activation)
        mlp = () if hidden is None else (nn.Linear(dim, hidden), act, nn.Linear(hidden, dim))
        super().__init__(SinusoidalEmbedding(dim, scale), *mlp)
        self.dim = dim
