"""Argument checks shared by the objectives and regularizers: fail at construction, naming the argument."""

from __future__ import annotations

import math
import numbers

__all__ = ["check_real"]


def check_real(name: str, value: object, *, positive: bool = False) -> float:
    """``value`` as a ``float`` if it is a finite real number, ``> 0`` when ``positive`` else ``>= 0``.

    Raises:
        TypeError: not a real number (a bool, a tensor, a string, a class...).
        ValueError: NaN, infinite, or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {value}")
    return value
