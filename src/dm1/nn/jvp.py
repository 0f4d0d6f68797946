"""Hand-written forward-mode derivatives (JVPs) of dm1's MLP building blocks, reusing a forward pass.

MeanFlow's target needs ``du/dt`` along the tangent ``(v, 0, 1)`` for some rows of a batch whose
ordinary forward pass (with gradient) is run anyway. The tangent of a network is a chain of linear maps
whose nonlinear factors depend only on the primal inputs of the nonlinear layers. So:

1. :func:`record_primal` records, during that forward pass, the input of every nonlinear layer
   (``nn.Mish``, ``nn.SiLU``, ``nn.LayerNorm``, :class:`~dm1.nn.SinusoidalEmbedding`) of a module,
   detached;
2. :func:`tangent` pushes a tangent through the module for the chosen rows with those inputs:
   ``nn.Linear`` -> ``W dx`` (no bias), ``nn.Mish`` / ``nn.SiLU`` -> ``act'(x) dx``, ``nn.LayerNorm`` ->
   ``g (dx - mean(dx) - x_hat mean(x_hat dx)) / sigma``, sinusoids -> their derivative,
   ``nn.Sequential`` / :class:`~dm1.nn.mlp.ResidualBlock` / :class:`~dm1.nn.ResidualMLP` -> chained.

No second primal pass, no forward-mode AD: the tangent costs about the matrix products of one forward
pass over the chosen rows. Equal to ``torch.func.jvp`` to float rounding (tested). Any other module
(a subclass that overrides ``forward``, an in-place ``nn.Mish``, a layer used twice included) makes
:func:`supports_tangent` false (callers then use ``torch.func.jvp``) and :func:`tangent` raise
``NotImplementedError``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from dm1.nn.embeddings import SinusoidalEmbedding
from dm1.nn.mlp import ResidualBlock, ResidualMLP

__all__ = ["PrimalInputs", "nonlinear_layers", "record_primal", "supports_tangent", "tangent", "tangent_gaps"]

#: nonlinear layer -> its input during the recorded forward pass ``[B, ...]`` (detached)
PrimalInputs = dict[nn.Module, Tensor]

_NONLINEAR = (nn.Mish, nn.SiLU, nn.LayerNorm, SinusoidalEmbedding)
#: class -> the forward whose derivative the rule implements (a subclass overriding it has no rule)
_FORWARDS = {
    cls: cls.forward
    for cls in (
        nn.Linear,
        nn.Mish,
        nn.SiLU,
        nn.LayerNorm,
        SinusoidalEmbedding,
        nn.Sequential,
        ResidualBlock,
        ResidualMLP,
    )
}


def _has_rule(module: nn.Module) -> bool:
    base = next((cls for cls in type(module).__mro__ if cls in _FORWARDS), None)
    if base is None or type(module).forward is not _FORWARDS[base]:
        return False
    return not getattr(module, "inplace", False)  # an in-place Mish would overwrite its recorded input


def nonlinear_layers(*modules: nn.Module) -> list[nn.Module]:
    """The nonlinear layers inside ``modules``, once per occurrence (a shared layer appears twice)."""
    return [
        m
        for root in modules
        for _, m in root.named_modules(remove_duplicate=False)
        if isinstance(m, _NONLINEAR)
    ]


def supports_tangent(module: nn.Module) -> bool:
    """Whether :func:`tangent` has a rule for ``module`` and everything inside it, and every nonlinear
    layer inside it occurs once (a shared layer's recorded input would be ambiguous)."""

    def rules(m: nn.Module) -> bool:
        return _has_rule(m) and all(rules(child) for child in m.children())

    layers = nonlinear_layers(module)
    return rules(module) and len(layers) == len(set(layers))


def tangent_gaps(module: nn.Module, prefix: str = "") -> list[str]:
    """Why :func:`supports_tangent` refuses ``module``, one entry per layer named by its path under
    ``prefix``: ``"<path> (<class>)"`` for a layer without a rule (the outermost one; an in-place
    activation or a subclass that overrides ``forward`` included), ``"<path> (<class>, shared)"`` for a
    nonlinear layer that occurs more than once. Empty when :func:`supports_tangent` accepts it."""

    def missing(m: nn.Module, path: str) -> list[str]:
        if not _has_rule(m):
            inplace = ", in place" if getattr(m, "inplace", False) else ""
            return [f"{path or type(m).__name__} ({type(m).__name__}{inplace})"]
        return [gap for name, child in m.named_children() for gap in missing(child, _join(path, name))]

    gaps = missing(module, prefix)
    seen: dict[nn.Module, str] = {}
    for name, layer in module.named_modules(remove_duplicate=False):
        if isinstance(layer, _NONLINEAR):
            if layer in seen:
                gaps.append(f"{_join(prefix, name)} ({type(layer).__name__}, shared with {seen[layer]})")
            seen.setdefault(layer, _join(prefix, name))
    return gaps


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix and name else prefix or name


@contextmanager
def record_primal(*modules: nn.Module) -> Iterator[PrimalInputs]:
    """Record the inputs of the nonlinear layers inside ``modules`` during the forward pass in the block.

    Raises ``RuntimeError`` if one layer runs twice in the block (its input would be ambiguous).
    """
    inputs: PrimalInputs = {}

    def store(layer: nn.Module, args: tuple) -> None:
        if layer in inputs:
            raise RuntimeError(f"{type(layer).__name__} ran twice while recording primal inputs")
        inputs[layer] = args[0].detach()

    layers = set(nonlinear_layers(*modules))
    handles = [layer.register_forward_pre_hook(store) for layer in layers]
    try:
        yield inputs
    finally:
        for handle in handles:
            handle.remove()


def _mish_slope(x: Tensor) -> Tensor:
    """``d/dx [x tanh(softplus(x))]``."""
    tanh_sp = torch.tanh(F.softplus(x))
    return tanh_sp + x * (1.0 - tanh_sp * tanh_sp) * torch.sigmoid(x)


def _silu_slope(x: Tensor) -> Tensor:
    """``d/dx [x sigmoid(x)]``."""
    sig = torch.sigmoid(x)
    return sig * (1.0 + x * (1.0 - sig))


def _layer_norm_tangent(norm: nn.LayerNorm, x: Tensor, dx: Tensor) -> Tensor:
    """Tangent of ``norm(x)`` for ``dx``: ``g (dx - mean(dx) - x_hat mean(x_hat dx)) / sigma`` over the
    normalised trailing dims (the bias has no tangent)."""
    dims = tuple(range(-len(norm.normalized_shape), 0))
    centred = x - x.mean(dims, keepdim=True)
    sigma = (centred.pow(2).mean(dims, keepdim=True) + norm.eps).sqrt()
    x_hat = centred / sigma
    d_hat = (dx - dx.mean(dims, keepdim=True) - x_hat * (x_hat * dx).mean(dims, keepdim=True)) / sigma
    return d_hat * norm.weight if norm.weight is not None else d_hat


def _primal(layer: nn.Module, inputs: PrimalInputs, rows: Tensor | slice | None) -> Tensor:
    if layer not in inputs:
        raise RuntimeError(f"no recorded input for {type(layer).__name__}: run the forward pass first")
    x = inputs[layer]
    return x if rows is None else x[rows]


def tangent(
    module: nn.Module, dx: Tensor, inputs: PrimalInputs, rows: Tensor | slice | None = None
) -> Tensor:
    """The tangent of ``module``'s output for the tangent ``dx`` of its input.

    Args:
        module: a module :func:`supports_tangent` accepts, run inside :func:`record_primal` before.
        dx: input tangent ``[R, ...]`` for the ``R`` chosen rows of the recorded batch.
        inputs: what :func:`record_primal` recorded.
        rows: indices ``[R]`` of the chosen rows in the recorded batch, or a ``slice`` of them (``None``:
            all rows).
    """
    if not _has_rule(module):
        raise NotImplementedError(f"no hand-written JVP for {type(module).__name__}; use torch.func.jvp")
    if isinstance(module, nn.Linear):
        return F.linear(dx, module.weight)
    if isinstance(module, nn.Mish):
        return _mish_slope(_primal(module, inputs, rows)) * dx
    if isinstance(module, nn.SiLU):
        return _silu_slope(_primal(module, inputs, rows)) * dx
    if isinstance(module, nn.LayerNorm):
        return _layer_norm_tangent(module, _primal(module, inputs, rows), dx)
    if isinstance(module, SinusoidalEmbedding):
        t = _primal(module, inputs, rows).reshape(-1, 1).to(module.frequencies.dtype)
        rate = module.scale * module.frequencies
        angles = t * rate
        dangles = dx.reshape(-1, 1) * rate
        return torch.cat([angles.cos() * dangles, -angles.sin() * dangles], dim=-1)
    if isinstance(module, ResidualBlock):
        return dx + tangent(module.body, dx, inputs, rows)
    children = (module.input, module.blocks, module.output) if isinstance(module, ResidualMLP) else module
    for child in children:
        dx = tangent(child, dx, inputs, rows)
    return dx
