"""``Dispersion``: attach a dispersive regularizer to named layers of any ``nn.Module``.

Forward hooks on the chosen submodules record their outputs while a :meth:`Dispersion.capture` block is
open *and* gradients are enabled; nothing is recorded otherwise (evaluation, ``torch.no_grad()`` target
passes), and the recorded tensors are dropped when the block closes. Because the features are the
outputs of the very forward pass whose loss is back-propagated, the regularizer's gradient reaches the
hooked layers' parameters (the reference code computed it in a second pass under ``no_grad``, which
made it a constant). Inside ``torch.func.jvp`` the captured tensors must leave the transform as its
auxiliary output (``has_aux=True``); :class:`~dm1.losses.MeanFlowLoss` does that.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from difflib import get_close_matches
from functools import partial

import torch
from tensordict import TensorDict
from torch import Tensor, nn

from dm1.losses.dispersive_regularizers import DispersiveLoss, InfoNCEL2
from dm1.utils.checks import check_real

__all__ = ["Dispersion", "FeatureStore", "gather_batch"]

#: layer name -> outputs recorded during one capture (one entry per call of the layer)
FeatureStore = dict[str, list[Tensor]]


class _GatherRows(torch.autograd.Function):
    """All ranks' ``[B, ...]`` rows concatenated in rank order; backward: the sum over ranks of the
    gradient, each rank keeping its own rows (an all-reduce of one contiguous tensor, which every
    backend supports; ``torch.distributed.nn.functional.all_gather``'s gloo path gave wrong gradients
    for the non-contiguous gradients a regularizer produces)."""

    @staticmethod
    def forward(ctx, features: Tensor) -> Tensor:
        world, rank = torch.distributed.get_world_size(), torch.distributed.get_rank()
        parts = [torch.empty_like(features) for _ in range(world)]
        torch.distributed.all_gather(parts, features.contiguous())
        ctx.rows = slice(rank * features.shape[0], (rank + 1) * features.shape[0])
        return torch.cat(parts, dim=0)

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        grad = grad.contiguous().clone()
        torch.distributed.all_reduce(grad)
        return grad[ctx.rows]


def gather_batch(features: Tensor) -> Tensor:
    """``features`` ``[B, ...]`` of every rank concatenated along the batch (``[W B, ...]``, rank order)
    when ``torch.distributed`` runs with several processes, else ``features`` itself.

    Differentiable: each rank computes the regularizer of the whole global batch, and its local rows
    receive the sum of all ranks' (equal) gradients, so that after DDP averages the gradients over
    ranks the result equals one process's regularizer over the global batch (``tests/test_distributed.py``).
    Every rank must call it for the same layers in the same order, with equal batch sizes.
    """
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return features
    if torch.distributed.get_world_size() == 1:
        return features
    return _GatherRows.apply(features)


def _diagnostic_key(layer: str) -> str:
    return "dispersive_" + layer.replace(".", "_")


def _unknown_layers_message(module: nn.Module, unknown: list[str], shown: int = 12) -> str:
    """Names the unknown layers with the closest valid names first (``difflib``), then the top-level
    children, so that the message stays short on large networks."""
    valid = [name for name, _ in module.named_modules() if name]
    hints = []
    for name in unknown:
        close = get_close_matches(name, valid, n=3, cutoff=0.5)
        hints.append(f"{name!r} (did you mean {', '.join(map(repr, close))}?)" if close else repr(name))
    top = [name for name in valid if "." not in name]
    listed = ", ".join(top[:shown]) + (f", ... ({len(top) - shown} more)" if len(top) > shown else "")
    return (
        f"unknown layer(s) {', '.join(hints)} in {type(module).__name__}; its top-level layers: {listed} "
        "(nested layers are dotted names from named_modules())"
    )


class Dispersion(nn.Module):
    """Dispersive regularization on the outputs of named submodules.

    Args:
        module: any ``nn.Module`` (the user's own included) containing the layers.
        layers: dotted names from ``module.named_modules()``, e.g. ``["time_embed", "cond_embed"]``.
        loss: the regularizer applied to each layer's output. Defaults to ``InfoNCEL2(tau=0.5)``.
        weight: ``alpha_disp``; ``loss_dispersive = weight * sum_l loss(H_l)``. Defaults to ``0.5``.
        max_rows: the regularizer sees at most ``max_rows`` rows of each (global) batch of ``B`` feature
            rows, every ``ceil(B / max_rows)``-th one: blocks of the batch (MeanFlow's ``r = t`` rows come
            first; under DDP each rank's rows follow the previous rank's) keep their proportions, at
            ``(max_rows / B)^2`` of the cost of the ``[B, B]`` pair terms. ``None``: every row. Defaults
            to ``None``.

    A hooked layer need not have parameters of its own (an activation after a ``Linear`` works: the
    gradient flows to the layers upstream of it); its output must depend on some trainable parameter,
    which :meth:`forward` checks on the recorded outputs.

    Raises:
        KeyError: a layer name not in ``module.named_modules()`` (the message lists close matches).
        TypeError: ``loss`` given as a class, or not a :class:`~dm1.losses.DispersiveLoss`; a ``weight``
            that is not a real number.
        ValueError: no layer; ``weight`` NaN, infinite or negative; ``max_rows`` below 2; a ``module``
            without trainable parameters.

    Outputs of :meth:`forward` (a TensorDict with empty batch size): ``loss_dispersive`` (weighted sum,
    differentiable) and ``dispersive_<layer>`` (unweighted, detached; dots in names become ``_``). A layer
    called several times in one pass contributes the mean of its per-call values. All recorded outputs
    go to the regularizer at once (:meth:`~dm1.losses.DispersiveLoss.dispersion_many`: InfoNCE-L2
    computes every layer's ``[B, B]`` matrix in one batched pass). Under ``torch.distributed`` with
    several processes the features of all ranks are gathered first (:func:`gather_batch`), so the
    regularizer sees the global batch, as one process would.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> net = nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 1))
        >>> disp = Dispersion(net, ["0"], InfoNCEL2(0.5), weight=0.5)
        >>> with disp.capture() as features:
        ...     out = net(torch.randn(16, 3))
        >>> losses = disp(features)
        >>> (out.mean() + losses["loss_dispersive"]).backward()
        >>> net[0].weight.grad is not None
        True
    """

    def __init__(
        self,
        module: nn.Module,
        layers: Sequence[str],
        loss: DispersiveLoss | None = None,
        weight: float = 0.5,
        max_rows: int | None = None,
    ) -> None:
        super().__init__()
        if isinstance(layers, str):
            layers = [layers]
        if not layers:
            raise ValueError("Dispersion needs at least one layer name")
        available = dict(module.named_modules())
        unknown = [name for name in layers if name not in available or name == ""]
        if unknown:
            raise KeyError(_unknown_layers_message(module, unknown))
        weight = check_real("weight", weight)
        if isinstance(loss, type):
            raise TypeError(
                f"loss must be a regularizer instance, got the class {loss.__name__}; "
                f"pass e.g. {loss.__name__}() or {loss.__name__}(0.5)"
            )
        if loss is not None and not isinstance(loss, DispersiveLoss):
            raise TypeError(f"loss must be a DispersiveLoss (dm1.losses), got {type(loss).__name__}")
        if not any(p.requires_grad for p in module.parameters()):
            raise ValueError(
                f"{type(module).__name__} has no trainable parameter: dispersion on its layers "
                "would put gradient nowhere"
            )
        if max_rows is not None and (
            isinstance(max_rows, bool) or not isinstance(max_rows, int) or max_rows < 2
        ):
            raise ValueError(
                f"max_rows must be an integer >= 2 (pairs need two rows) or None, got {max_rows!r}"
            )
        self.max_rows = max_rows
        self.layers = list(dict.fromkeys(layers))
        self.loss = loss if loss is not None else InfoNCEL2()
        self.weight = weight
        self._store: FeatureStore | None = None
        self._handles = [
            available[name].register_forward_hook(partial(self._record, name)) for name in self.layers
        ]

    def _record(self, name: str, _module: nn.Module, _args: tuple, output: object) -> None:
        if self._store is None or not torch.is_grad_enabled():
            return
        if not isinstance(output, Tensor):
            raise TypeError(
                f"layer {name!r} returned {type(output).__name__}; Dispersion needs a tensor output [B, ...]"
            )
        self._store.setdefault(name, []).append(output)

    @contextmanager
    def capture(self) -> Iterator[FeatureStore]:
        """Record the hooked layers' outputs of the forward passes run inside the block.

        Yields the :data:`FeatureStore` being filled; the hooks stop recording when the block exits.
        """
        if self._store is not None:
            raise RuntimeError("Dispersion.capture() blocks cannot be nested")
        store: FeatureStore = {}
        self._store = store
        try:
            yield store
        finally:
            self._store = None

    @property
    def capturing(self) -> bool:
        return self._store is not None

    def forward(self, features: Mapping[str, Sequence[Tensor]]) -> TensorDict:
        missing = [name for name in self.layers if not features.get(name)]
        if missing:
            raise RuntimeError(
                f"no output recorded for layer(s) {missing}: were they called inside Dispersion.capture() "
                "with gradients enabled, and is the regularizer attached to the network being trained?"
            )
        inert = [name for name in self.layers if not any(f.requires_grad for f in features[name])]
        if inert:
            raise RuntimeError(
                f"the output of layer(s) {inert} depends on no trainable parameter (a parameter-free layer "
                "fed by the inputs, or frozen weights), so dispersion on it would put gradient nowhere; "
                "hook a layer with trainable parameters upstream"
            )
        out = TensorDict({}, batch_size=[])
        recorded = [f for name in self.layers for f in features[name]]
        values = self.loss.dispersion_many([self._subsample(gather_batch(f)) for f in recorded])
        total, start = 0.0, 0
        for name in self.layers:
            count = len(features[name])
            value = values[start : start + count].mean()
            start += count
            out.set(_diagnostic_key(name), value.detach())
            total = total + value
        out.set("loss_dispersive", self.weight * total)
        return out

    def _subsample(self, features: Tensor) -> Tensor:
        """Every ``ceil(B / max_rows)``-th row (``max_rows=None``: all ``B``)."""
        if self.max_rows is None or features.shape[0] <= self.max_rows:
            return features
        return features[:: -(-features.shape[0] // self.max_rows)]

    def remove(self) -> None:
        """Detach the hooks; the module behaves as if this object had never existed."""
        for handle in self._handles:
            handle.remove()
        self._handles.clear()

    def extra_repr(self) -> str:
        rows = f", max_rows={self.max_rows}" if self.max_rows is not None else ""
        return f"layers={self.layers}, weight={self.weight}{rows}"
