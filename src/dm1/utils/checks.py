"""Range checks that the config dataclasses run in ``__post_init__``."""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["check_at_least"]


def check_at_least(config: object, names: Iterable[str], least: int = 1) -> None:
    """``ValueError`` ``"<name> must be >= <least>, got <value>"`` for the first of the attributes
    ``names`` of ``config`` below ``least`` (``None`` passes: where a field allows it)."""
    for name in names:
        value = getattr(config, name)
        if value is not None and value < least:
            raise ValueError(f"{name} must be >= {least}, got {value}")
