"""Old names kept for one release: a module ``__getattr__`` that serves each renamed attribute under its
old name with a :class:`DeprecationWarning` (moved *modules* are served by the finder in :mod:`dm1`)."""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable, Mapping

__all__ = ["renamed_attributes"]


def renamed_attributes(module_name: str, renames: Mapping[str, str]) -> Callable[[str], object]:
    """``__getattr__`` for module ``module_name``: ``renames`` maps each old attribute name to its new one."""

    def __getattr__(name: str) -> object:
        if name not in renames:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
        warnings.warn(
            f"{module_name}.{name} is now {module_name}.{renames[name]}; the old name is removed in dm1 0.3",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(sys.modules[module_name], renames[name])

    return __getattr__
