"""Where ``python -m dm1.eval`` gets its policy from: a checkpoint (``--checkpoint``, read by
:func:`dm1.train.load_policy`) or a factory in code (``--policy module:factory``, :func:`load_factory`).
Both give a :class:`~dm1.train.LoadedPolicy`, the policy with the contract its evaluation is built from
(:meth:`dm1.eval.EvalSetup.for_policy`)."""

from __future__ import annotations

import importlib

from dm1.train.inference_checkpoint import LoadedPolicy

__all__ = ["load_factory"]


def load_factory(spec: str) -> LoadedPolicy:
    """``factory()`` for ``spec = "package.module:factory"``, called without arguments; ``TypeError``
    unless it returns a :class:`~dm1.train.LoadedPolicy`."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"policy factory must look like 'package.module:factory', got {spec!r}")
    factory = getattr(importlib.import_module(module_name), attr)
    loaded = factory()
    if not isinstance(loaded, LoadedPolicy):
        raise TypeError(f"{spec}() returned {type(loaded).__name__}, expected dm1.eval.LoadedPolicy")
    return loaded
