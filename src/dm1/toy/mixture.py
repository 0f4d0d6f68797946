"""Synthetic conditional mixtures for checking one-step generation, and their sample metrics.

:class:`ToyMixture`, the 2-D picture: condition ``c ~ U(-1, 1)`` (``observation [N, 1, 1]``); action
chunk ``[N, 1, 2]`` (chunk length 1) from ``n_modes`` equally weighted isotropic Gaussians of std ``std`` at
radius ``radius``, rotated by the angle ``pi * c / 2``. A collapsed policy (the mean) or one that drops
modes is caught by :func:`mode_coverage`.

:class:`ChunkMixture`, robot-shaped: a Can-sized observation ``[N, 1, 23]`` and action chunks
``[N, 4, 7]`` in ``[-1, 1]`` from a few modes whose centres are smooth nonlinear functions of the
observation; :func:`chunk_precision` scores samples by their distance to the nearest mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torch import Tensor

__all__ = [
    "ChunkMixture",
    "ReferencePolicy",
    "ToyMixture",
    "chunk_precision",
    "evaluate_toy",
    "mode_coverage",
    "sliced_wasserstein",
]


@dataclass(frozen=True)
class ToyMixture:
    """The task. ``sample(n, generator)`` -> TensorDict with ``observation`` and ``action``."""

    n_modes: int = 4
    radius: float = 0.6
    std: float = 0.08

    def modes(self, condition: Tensor) -> Tensor:
        """Mode centres ``[N, n_modes, 2]`` for conditions ``[N]``."""
        angles = math.pi * condition[:, None] / 2 + 2 * math.pi * torch.arange(self.n_modes) / self.n_modes
        return self.radius * torch.stack([angles.cos(), angles.sin()], dim=-1)

    def sample_actions(self, condition: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``[N, 1, 2]`` actions for conditions ``[N]``."""
        n = condition.shape[0]
        which = torch.randint(0, self.n_modes, (n,), generator=generator)
        centre = self.modes(condition)[torch.arange(n), which]
        return (centre + self.std * torch.randn(n, 2, generator=generator)).unsqueeze(1)

    def sample(self, n: int, generator: torch.Generator | None = None) -> TensorDict:
        condition = torch.rand(n, generator=generator) * 2 - 1
        return TensorDict(
            {"observation": condition.view(n, 1, 1), "action": self.sample_actions(condition, generator)}, [n]
        )


@dataclass(frozen=True)
class ChunkMixture:
    """Observation ``o ~ U(-1, 1)^obs_dim``; chunk ``a = 0.8 tanh(W_k o + b_k) + std * noise`` for a mode
    ``k`` drawn uniformly from ``n_modes``, reshaped to ``[chunk_len, action_dim]``. ``W_k``, ``b_k`` are
    fixed by ``seed`` (the task), separate from the sampling generator (the data)."""

    obs_dim: int = 23
    chunk_len: int = 4
    action_dim: int = 7
    n_modes: int = 2
    std: float = 0.02
    seed: int = 0

    def _maps(self) -> tuple[Tensor, Tensor]:
        g = torch.Generator().manual_seed(self.seed)
        out = self.chunk_len * self.action_dim
        weight = torch.randn(self.n_modes, self.obs_dim, out, generator=g) * (1.5 / math.sqrt(self.obs_dim))
        bias = torch.randn(self.n_modes, out, generator=g)
        return weight, bias

    def modes(self, observation: Tensor) -> Tensor:
        """Mode centres ``[N, n_modes, chunk_len, action_dim]`` for observations ``[N, obs_dim]``."""
        weight, bias = self._maps()
        centres = 0.8 * torch.tanh(torch.einsum("nd,kdo->nko", observation, weight) + bias)
        return centres.reshape(observation.shape[0], self.n_modes, self.chunk_len, self.action_dim)

    def sample(self, n: int, generator: torch.Generator | None = None) -> TensorDict:
        """``observation [n, 1, obs_dim]`` and ``action [n, chunk_len, action_dim]``."""
        obs = torch.rand(n, self.obs_dim, generator=generator) * 2 - 1
        which = torch.randint(0, self.n_modes, (n,), generator=generator)
        centre = self.modes(obs)[torch.arange(n), which]
        action = centre + self.std * torch.randn(centre.shape, generator=generator)
        return TensorDict({"observation": obs.unsqueeze(1), "action": action}, [n])


def chunk_precision(samples: Tensor, modes: Tensor, tolerance: float) -> tuple[float, float]:
    """``(precision, coverage)`` of chunks ``[N, H, A]`` against mode centres ``[N, K, H, A]``.

    A sample *hits* when its RMS distance to the nearest centre is below ``tolerance``; precision is the
    share of hits, coverage the smallest share of the samples any one mode receives as hits, times
    ``K`` (1 for an even split, 0 when a mode is dropped).
    """
    rms = (samples.unsqueeze(1) - modes).pow(2).flatten(2).mean(-1).sqrt()
    nearest, which = rms.min(dim=1)
    hit = nearest < tolerance
    counts = torch.bincount(which[hit], minlength=modes.shape[1]).float()
    return float(hit.float().mean()), float(counts.min() * modes.shape[1] / samples.shape[0])


def sliced_wasserstein(
    x: Tensor, y: Tensor, projections: int = 256, generator: torch.Generator | None = None
) -> float:
    """Sliced 2-Wasserstein distance between equal-size samples ``[N, d]`` (random unit directions)."""
    if x.shape != y.shape:
        raise ValueError(f"samples must have equal shapes, got {tuple(x.shape)} and {tuple(y.shape)}")
    dirs = torch.nn.functional.normalize(torch.randn(x.shape[1], projections, generator=generator), dim=0)
    px, _ = torch.sort(x.float() @ dirs, dim=0)
    py, _ = torch.sort(y.float() @ dirs, dim=0)
    return float((px - py).pow(2).mean().sqrt())


def mode_coverage(samples: Tensor, modes: Tensor, std: float, min_share: float = 0.05) -> tuple[float, float]:
    """``(coverage, precision)`` for samples ``[N, 2]`` of one condition with mode centres ``[K, 2]``.

    A sample *hits* its nearest mode if it is within ``4 std`` of it; precision is the share of hits, and
    coverage the share of modes that receive at least ``min_share`` of the samples as hits.
    """
    dist = torch.cdist(samples.float(), modes.float())
    nearest, which = dist.min(dim=1)
    hit = nearest < 4 * std
    counts = torch.bincount(which[hit], minlength=modes.shape[0]).float()
    coverage = float((counts >= min_share * samples.shape[0]).float().mean())
    return coverage, float(hit.float().mean())


class ReferencePolicy:
    """Draws from the true mixture: the sampling-noise floor of :func:`evaluate_toy`'s metrics."""

    def __init__(self, toy: ToyMixture) -> None:
        self.toy = toy
        self.nfe = 0
        self.generator: torch.Generator | None = None

    def __call__(self, td: TensorDict) -> TensorDict:
        td.set("action", self.toy.sample_actions(td.get("observation").flatten(), self.generator))
        return td


@torch.no_grad()
def evaluate_toy(
    policy, toy: ToyMixture, nfe: int, conditions: int = 8, samples: int = 512, seed: int = 0
) -> dict[str, float]:
    """Mean sliced W2, mode coverage and precision of ``policy`` at ``nfe`` NFE over a grid of conditions."""
    gen = torch.Generator().manual_seed(seed)
    policy.nfe = nfe
    policy.generator = gen
    rows = []
    for c in torch.linspace(-0.9, 0.9, conditions):
        cond = c.expand(samples)
        obs = TensorDict({"observation": cond.reshape(samples, 1, 1)}, [samples])
        generated = policy(obs)["action"][:, 0]
        reference = toy.sample_actions(cond, gen)[:, 0]
        coverage, precision = mode_coverage(generated, toy.modes(c.view(1))[0], toy.std)
        rows.append((sliced_wasserstein(generated, reference, generator=gen), coverage, precision))
    w2, coverage, precision = (sum(col) / len(rows) for col in zip(*rows, strict=True))
    return {"nfe": nfe, "sliced_w2": w2, "mode_coverage": coverage, "precision": precision}
