"""A 2-D conditional mixture of Gaussians for checking one-step generation, and its sample metrics.

Condition ``c ~ U(-1, 1)`` (``observation [N, 1, 1]``); action chunk ``[N, 1, 2]`` (horizon 1) from
``n_modes`` equally weighted isotropic Gaussians of std ``std`` at radius ``radius``, rotated by the angle
``pi * c / 2``. A collapsed policy (the mean) or one that drops modes is caught by :func:`mode_coverage`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torch import Tensor

__all__ = ["ReferencePolicy", "ToyMixture", "evaluate_toy", "mode_coverage", "sliced_wasserstein"]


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
        self.steps = 0
        self.generator: torch.Generator | None = None

    def __call__(self, td: TensorDict) -> TensorDict:
        td.set("action", self.toy.sample_actions(td.get("observation").flatten(), self.generator))
        return td


@torch.no_grad()
def evaluate_toy(
    policy, toy: ToyMixture, steps: int, conditions: int = 8, samples: int = 512, seed: int = 0
) -> dict[str, float]:
    """Mean sliced W2, mode coverage and precision of ``policy`` at ``steps`` NFE over a grid of conditions."""
    gen = torch.Generator().manual_seed(seed)
    policy.steps = steps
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
    return {"steps": steps, "sliced_w2": w2, "mode_coverage": coverage, "precision": precision}
