"""Dispersive regularizers: scalar losses that are lowest when a batch of features is spread apart.

Every regularizer maps features ``h`` of shape ``[B, ...]`` (flattened per sample to ``[B, d]``) to a
scalar and needs ``B >= 2``. Pairs are all ordered pairs ``i != j`` (no positive pairs, as in
"Diffuse and Disperse", Wang & He 2025): the paper's InfoNCE formulas with a positive ``j`` in the
numerator would *pull* every pair together and push them apart at once; without positives the loss is
a pure repulsion, which is what dispersion means. Distances are per dimension,
``D_ij = ||h_i - h_j||^2 / d``, so one temperature or margin means the same thing for a 16-d time
embedding and a 256-d condition embedding. See ``docs/conventions.md`` for the mapping to the paper.

No value is clamped: every pair contributes gradient (the reference code clamped distances to
``[-10, 10]``, which zeroes the gradient of distant pairs). :class:`InfoNCEL2` measures distances in
units of the batch's spread by default, which bounds it without a clamp.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from dm1.utils.checks import check_real

__all__ = ["Covariance", "DispersiveLoss", "Hinge", "InfoNCECosine", "InfoNCEL2"]


def _flatten(features: Tensor) -> Tensor:
    if features.ndim < 2:
        raise ValueError(f"dispersive loss expects features of shape [B, ...], got {tuple(features.shape)}")
    if features.shape[0] < 2:
        raise ValueError(
            f"dispersive loss needs a batch of at least 2 samples, got batch size {features.shape[0]} "
            f"(features of shape {tuple(features.shape)})"
        )
    flat = features.reshape(features.shape[0], -1)
    return flat if flat.dtype in (torch.float32, torch.float64) else flat.float()


def _off_diagonal(matrix: Tensor) -> Tensor:
    """The ``B (B - 1)`` off-diagonal entries of a square ``[B, B]`` matrix, flattened."""
    b = matrix.shape[0]
    return matrix.flatten()[1:].view(b - 1, b + 1)[:, :-1].flatten()


def _scaled_sq_dist(h: Tensor, scale: Tensor) -> Tensor:
    """``[..., B, B]``: ``scale * ||h_i - h_j||^2`` for features ``h`` ``[..., B, d]`` and ``scale`` ``[...]``.

    One (batched) matmul of augmented features, ``[h_i, |h_i|^2, 1] . scale [-2 h_j, 1, |h_j|^2]``, so the
    ``[B, B]`` matrix is written once (no separate norm broadcast, subtraction and scaling passes). Entries
    can be a rounding error off zero for (near-)identical pairs; centre ``h`` first to keep that small.
    """
    sq = h.pow(2).sum(-1, keepdim=True)
    ones = torch.ones_like(sq)
    left = torch.cat([h, sq, ones], dim=-1)
    right = torch.cat([-2.0 * h, ones, sq], dim=-1) * scale[..., None, None]
    return left @ right.transpose(-1, -2)


def _log_mean_exp_off_diagonal(logits: Tensor) -> Tensor:
    """``[...]``: ``log(1 / (B (B - 1)) sum_{i != j} exp(logits_ij))`` of ``[..., B, B]`` logits (the
    diagonal masked out, stable for any range)."""
    b = logits.shape[-1]
    diagonal = torch.eye(b, dtype=torch.bool, device=logits.device)
    masked = logits.masked_fill(diagonal, float("-inf"))
    return torch.logsumexp(masked.flatten(-2), dim=-1) - math.log(b * (b - 1))


class DispersiveLoss(nn.Module, metaclass=abc.ABCMeta):
    """Base class: ``forward(features [B, ...]) -> scalar``; subclasses implement :meth:`dispersion`."""

    def forward(self, features: Tensor) -> Tensor:
        return self.dispersion(_flatten(features))

    @abc.abstractmethod
    def dispersion(self, h: Tensor) -> Tensor:
        """The regularizer on flattened features ``h`` of shape ``[B, d]`` (``B >= 2``)."""

    def dispersion_many(self, features: Sequence[Tensor]) -> Tensor:
        """``[N]``: the regularizer of each of ``N`` feature tensors ``[B_k, ...]`` (e.g. every hooked
        layer of one pass); :class:`~dm1.losses.Dispersion` calls this once per step. Subclasses may
        compute all ``N`` in one fused pass; the values equal ``self(f)`` each, to float rounding."""
        return torch.stack([self(f) for f in features])


class InfoNCEL2(DispersiveLoss):
    r"""InfoNCE with squared L2 distance and no positive pairs.

    .. math:: \mathcal{L} = \log \frac{1}{B(B-1)} \sum_{i \ne j} \exp(-D_{ij} / \tau),
              \qquad D_{ij} = \frac{\|h_i - h_j\|_2^2}{d\, s^2}

    With ``normalize=True`` (default) ``s^2`` is the batch's mean squared deviation from its mean,
    ``s^2 = \frac{1}{B d} \sum_i \|h_i - \bar h\|^2`` (differentiated through): distances are measured in
    units of the batch's own spread, so the loss cannot be lowered by scaling the features up, only by
    spreading them more evenly. The mean of ``D`` over pairs is then fixed (``2B / (B - 1)``), and the loss
    lies in ``[-2B / ((B - 1) tau), 0]``: the lower end for an equidistant batch, 0 for a collapsed one.

    ``normalize=False`` gives ``s = 1`` (the paper's form; range ``(-inf, 0]``): without positive pairs
    its gradient grows with the feature scale, so a network lowers it without bound by inflating the
    hooked layer, which swamped MeanFlow's plain-MSE objective on Can (``docs/results.md``).

    Invariant to batch permutation and to a common translation of all features, and with ``normalize``
    to a common rescaling. The paper's ``2 tau^2`` denominator corresponds to ``d * tau`` here.

    Args:
        tau: temperature. Defaults to ``0.5``.
        normalize: measure distances in units of the batch spread. Defaults to ``True``.
        eps: added to ``s^2`` (a collapsed batch gives ``D = 0``, not NaN). Defaults to ``1e-8``.
    """

    def __init__(self, tau: float = 0.5, normalize: bool = True, eps: float = 1e-8) -> None:
        super().__init__()
        self.tau = check_real("tau", tau, positive=True)
        self.normalize = normalize
        self.eps = eps

    def dispersion(self, h: Tensor) -> Tensor:
        return self.dispersion_many([h])[0]

    def dispersion_many(self, features: Sequence[Tensor]) -> Tensor:
        """All ``N`` values in one pass when the batches agree: each ``[B, d_k]`` is centred (same
        distances; rounding errors scale with the spread) and zero-padded to the largest ``d`` (which
        changes no distance), the per-item scale ``-1 / (tau d_k s_k^2)`` keeps each item's own ``d_k``
        and spread, and one batched matmul gives the ``[N, B, B]`` logits."""
        flat = [_flatten(f) for f in features]
        if len({h.shape[0] for h in flat}) > 1:
            return super().dispersion_many(features)
        width = max(h.shape[1] for h in flat)
        centred = torch.stack(
            [nn.functional.pad(h - h.mean(0, keepdim=True), (0, width - h.shape[1])) for h in flat]
        )
        dims = centred.new_tensor([h.shape[1] for h in flat])
        if self.normalize:
            spread = centred.pow(2).sum((1, 2)) / (centred.shape[1] * dims) + self.eps
        else:
            spread = torch.ones_like(dims)
        return _log_mean_exp_off_diagonal(_scaled_sq_dist(centred, -1.0 / (self.tau * dims * spread)))


class InfoNCECosine(DispersiveLoss):
    r"""InfoNCE with cosine similarity and no positive pairs.

    .. math:: \mathcal{L} = \log \frac{1}{B(B-1)} \sum_{i \ne j} \exp(\cos(h_i, h_j) / \tau)

    Range ``[-1/tau, 1/tau]``; ``1/tau`` for a batch whose features all point the same way. Invariant to
    batch permutation and to a positive rescaling of each feature vector.

    Args:
        tau: temperature. Defaults to ``0.5``.
        eps: norm floor of :func:`torch.nn.functional.normalize` (only matters for all-zero features).
            Defaults to ``1e-8``.
    """

    def __init__(self, tau: float = 0.5, eps: float = 1e-8) -> None:
        super().__init__()
        self.tau = check_real("tau", tau, positive=True)
        self.eps = eps

    def dispersion(self, h: Tensor) -> Tensor:
        unit = nn.functional.normalize(h, dim=-1, eps=self.eps)
        return _log_mean_exp_off_diagonal(unit @ unit.T / self.tau)


class Hinge(DispersiveLoss):
    r"""Hinge on the per-dimension (RMS) distance: pairs closer than ``margin`` are pushed apart.

    .. math:: \mathcal{L} = \frac{1}{B(B-1)} \sum_{i \ne j} \max(0, \delta - \sqrt{D_{ij} + \epsilon})

    Range ``[0, margin]``; ``margin`` (minus ``sqrt(eps)``) for a collapsed batch, 0 once every pair is at
    least ``margin`` apart. The ``eps`` inside the square root keeps the gradient finite (zero, by
    symmetry) for identical pairs instead of NaN; distances a rounding error below zero are floored at 0
    first (such pairs have zero gradient by symmetry anyway).

    Args:
        margin: minimum desired RMS distance ``delta``. Defaults to ``1.0``.
        eps: Defaults to ``1e-12``.
    """

    def __init__(self, margin: float = 1.0, eps: float = 1e-12) -> None:
        super().__init__()
        self.margin = check_real("margin", margin, positive=True)
        self.eps = eps

    def dispersion(self, h: Tensor) -> Tensor:
        sq_dist = _scaled_sq_dist(h - h.mean(0, keepdim=True), h.new_tensor(1.0 / h.shape[1]))
        dist = torch.sqrt(_off_diagonal(sq_dist).clamp_min(0.0) + self.eps)
        return torch.relu(self.margin - dist).mean()


class Covariance(DispersiveLoss):
    r"""Decorrelation of feature dimensions plus a floor on each dimension's variance.

    .. math:: \mathcal{L} = \frac{1}{d} \sum_{k \ne l} C_{kl}^2
              + \lambda_{var} \frac{1}{d} \sum_k \max(0, \sigma_{min} - C_{kk}),
              \qquad C = \mathrm{Cov}(H) \ (\text{unbiased})

    The paper's form divided by ``d`` (so the value does not grow with the width). Invariant to batch
    permutation and translation. A collapsed batch has ``C = 0`` and the largest variance term
    (``lambda_var * sigma_min``); batches with strongly correlated dimensions can score higher through the
    off-diagonal term, which is the point of that term.

    Args:
        lambda_var: weight of the variance floor. Defaults to ``1.0``.
        sigma_min: minimum desired variance per dimension. Defaults to ``1.0``.
    """

    def __init__(self, lambda_var: float = 1.0, sigma_min: float = 1.0) -> None:
        super().__init__()
        self.lambda_var = check_real("lambda_var", lambda_var)
        self.sigma_min = check_real("sigma_min", sigma_min, positive=True)

    def dispersion(self, h: Tensor) -> Tensor:
        centered = h - h.mean(0, keepdim=True)
        cov = centered.T @ centered / (h.shape[0] - 1)
        d = h.shape[1]
        off = _off_diagonal(cov).pow(2).sum() / d if d > 1 else cov.new_zeros(())
        var = torch.relu(self.sigma_min - cov.diagonal()).sum() / d
        return off + self.lambda_var * var
