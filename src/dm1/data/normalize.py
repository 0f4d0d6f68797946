"""Min-max normalisation of TensorDict entries to ``[-1, 1]`` (the paper's convention).

For a feature with dataset minimum ``low`` and maximum ``high`` the map is
``x_n = 2 (x - low) / (high - low) - 1``; a constant feature (``high - low < eps``) maps to 0 and
denormalises back to ``low``. Statistics are per feature: ``low``/``high`` have the entry's trailing
feature shape (e.g. ``[obs_dim]`` for an ``observation`` of shape ``[*B, T_obs, obs_dim]``) and
broadcast over leading batch/time dims.

The statistics travel with a policy: :meth:`MinMaxNormalizer.state` returns a plain dict of tensors and
strings that ``torch.save`` stores and ``torch.load(..., weights_only=True)`` reads back, and
:meth:`MinMaxNormalizer.from_state` rebuilds the normaliser.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn

from dm1.utils.checks import check_range, check_real

__all__ = ["MinMaxNormalizer"]


class MinMaxNormalizer(nn.Module):
    """Per-feature affine map of selected TensorDict keys to ``[-1, 1]`` and back.

    Args:
        stats: ``{key: (low, high)}``; ``low`` and ``high`` are tensors of the feature shape.
        eps: ranges narrower than this are treated as constant features. Defaults to ``1e-6``.

    Raises ``ValueError`` for statistics that cannot be a dataset's: non-finite, ``high < low``, or every
    feature of a key constant.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> norm = MinMaxNormalizer({"action": (torch.zeros(2), torch.tensor([1.0, 4.0]))})
        >>> td = norm.normalize(TensorDict({"action": torch.tensor([[0.5, 4.0]])}, [1]))
        >>> td["action"]
        tensor([[0., 1.]])
    """

    def __init__(self, stats: Mapping[str, tuple[Tensor, Tensor]], eps: float = 1e-6) -> None:
        super().__init__()
        if not stats:
            raise ValueError("MinMaxNormalizer needs statistics for at least one key")
        self.eps = check_real("MinMaxNormalizer eps", eps, positive=True)
        self.keys = list(stats)
        for i, key in enumerate(self.keys):
            low, high = (torch.as_tensor(s, dtype=torch.float32) for s in stats[key])
            if low.shape != high.shape:
                raise ValueError(
                    f"stats for {key!r}: low shape {tuple(low.shape)} != high {tuple(high.shape)}"
                )
            if not torch.isfinite(low).all() or not torch.isfinite(high).all():
                raise ValueError(f"stats for {key!r} contain non-finite values")
            if (high < low).any():
                raise ValueError(f"stats for {key!r}: some high < low")
            if low.numel() and ((high - low) < eps).all():
                raise ValueError(
                    f"stats for {key!r}: every feature is constant (high - low < {eps:g}); the {key!r} values "
                    "would all map to one point (damaged statistics?)"
                )
            self.register_buffer(f"low_{i}", low)
            self.register_buffer(f"high_{i}", high)

    @classmethod
    def from_data(
        cls, data: Mapping[str, Tensor], feature_ndim: Mapping[str, int] | None = None, quantile: float = 0.0
    ) -> MinMaxNormalizer:
        """Statistics over all leading dims of each tensor; ``feature_ndim[key]`` trailing dims are kept
        (default 1). ``quantile`` > 0 takes the ``quantile`` and ``1 - quantile`` quantiles as bounds
        instead of the minimum and maximum (robust to a few outliers)."""
        check_range("quantile", quantile, low=0, high=0.5, high_inclusive=False)
        stats = {}
        for key, value in data.items():
            nd = (feature_ndim or {}).get(key, 1)
            flat = torch.as_tensor(value, dtype=torch.float32).reshape(-1, *value.shape[value.ndim - nd :])
            if flat.shape[0] == 0:
                raise ValueError(f"cannot compute statistics for {key!r}: no samples")
            if quantile:
                q = torch.tensor([quantile, 1.0 - quantile], dtype=torch.float64)
                low, high = torch.quantile(flat.flatten(1).double(), q, dim=0).float()
                stats[key] = (low.view(flat.shape[1:]), high.view(flat.shape[1:]))
            else:
                stats[key] = (flat.amin(0), flat.amax(0))
        return cls(stats)

    def _bounds(self, key: str) -> tuple[Tensor, Tensor, Tensor]:
        i = self.keys.index(key)
        low, high = getattr(self, f"low_{i}"), getattr(self, f"high_{i}")
        span = high - low
        constant = span < self.eps
        return low, torch.where(constant, torch.ones_like(span), span), constant

    def normalize_tensor(self, key: str, x: Tensor) -> Tensor:
        low, span, constant = self._bounds(key)
        out = 2.0 * (x - low) / span - 1.0
        return torch.where(constant, torch.zeros_like(out), out)

    def denormalize_tensor(self, key: str, x: Tensor) -> Tensor:
        low, span, constant = self._bounds(key)
        out = (x + 1.0) * 0.5 * span + low
        return torch.where(constant, low.expand_as(out), out)

    def affine(self, key: str, inverse: bool = False) -> tuple[Tensor, Tensor]:
        """``(scale, offset)`` with ``normalize_tensor(key, x) == x * scale + offset`` (``inverse``: the
        same for :meth:`denormalize_tensor`), equal to float rounding; constant features get scale 0.
        The form a deployed policy folds into one multiply-add per key (:mod:`dm1.deploy`)."""
        low, span, constant = self._bounds(key)
        if inverse:
            half = torch.where(constant, torch.zeros_like(span), 0.5 * span)
            return half, low + half
        scale = torch.where(constant, torch.zeros_like(span), 2.0 / span)
        return scale, torch.where(constant, torch.zeros_like(span), -2.0 * low / span - 1.0)

    def normalize(self, td: TensorDictBase, keys: Iterable[str] | None = None) -> TensorDictBase:
        """Normalise ``keys`` (default: every key with statistics) of ``td`` in place and return it."""
        for key in self.keys if keys is None else keys:
            td.set(key, self.normalize_tensor(key, td.get(key)))
        return td

    def denormalize(self, td: TensorDictBase, keys: Iterable[str] | None = None) -> TensorDictBase:
        """Inverse of :meth:`normalize`, in place."""
        for key in self.keys if keys is None else keys:
            td.set(key, self.denormalize_tensor(key, td.get(key)))
        return td

    def check_shapes(self, **shapes: tuple[int, ...]) -> None:
        """``ValueError`` unless the statistics of each named key have that feature shape, e.g.
        ``check_shapes(observation=(19,), action=(7,))``."""
        for key, shape in shapes.items():
            found = tuple(getattr(self, f"low_{self.keys.index(key)}").shape) if key in self.keys else None
            if found != tuple(shape):
                raise ValueError(
                    f"normalizer statistics for {key!r} must have shape {tuple(shape)}, got {found}"
                )

    def state(self) -> dict:
        """Plain dict (strings and tensors) for checkpoints loadable with ``weights_only=True``."""
        return {
            "keys": list(self.keys),
            "eps": self.eps,
            "low": [getattr(self, f"low_{i}").clone() for i in range(len(self.keys))],
            "high": [getattr(self, f"high_{i}").clone() for i in range(len(self.keys))],
        }

    @classmethod
    def from_state(cls, state: Mapping) -> MinMaxNormalizer:
        try:
            stats = {
                k: (lo, hi) for k, lo, hi in zip(state["keys"], state["low"], state["high"], strict=True)
            }
            return cls(stats, eps=state["eps"])
        except (KeyError, ValueError, TypeError) as err:
            raise ValueError(f"invalid normaliser state: {err}") from err
