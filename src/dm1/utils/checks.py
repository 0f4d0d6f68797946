"""Range checks of configuration values and arguments, run where they are set (a config's ``__post_init__``,
a constructor): one place for their ``ValueError`` messages, ``"<name> must be <range>, got <value>"``."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable

__all__ = ["check_at_least", "check_range", "check_real"]


def check_range(
    name: str,
    value: object,
    *,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
    finite: bool = False,
    integer: bool = False,
    none_ok: bool = False,
    high_name: str | None = None,
    suffix: str = "",
) -> None:
    """``ValueError`` unless ``value`` lies within ``low`` and ``high`` (``None``: no such bound).

    NaN fails any bound. The message states the range::

        lr must be > 0, got 0                          low=0, low_inclusive=False
        adam_beta1 must be in [0, 1), got 1.5          low=0, high=1, high_inclusive=False
        alpha must be finite and >= 0, got nan         low=0, finite=True
        width must be an integer >= 1, got 2.5         low=1, integer=True
        ema_power must be > 0 or None, got -1          low=0, low_inclusive=False, none_ok=True
        act_steps must be in [1, chunk_len=4], got 5   low=1, high=4, high_name="chunk_len"
        deadline_s must be > 0 seconds, got 0          low=0, low_inclusive=False, suffix="seconds"

    Args:
        finite: NaN and infinities fail.
        integer: anything but an ``int`` fails (a ``bool`` too); the message shows the value's ``repr``.
        none_ok: ``None`` passes.
        high_name: what ``high`` is, shown as ``<high_name>=<high>``.
        suffix: words after the range: a unit, or where a bound comes from.
    """
    if value is None and none_ok:
        return
    if integer:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = not finite or math.isfinite(value)
    ok = (
        ok
        and (low is None or (low <= value if low_inclusive else low < value))
        and (high is None or (value <= high if high_inclusive else value < high))
    )
    if ok:
        return
    high_text = high if high_name is None else f"{high_name}={high}"
    if high is None:
        bounds = f"{'>=' if low_inclusive else '>'} {low}"
    elif low is None:
        bounds = f"{'<=' if high_inclusive else '<'} {high_text}"
    else:
        bounds = f"in {'[' if low_inclusive else '('}{low}, {high_text}{']' if high_inclusive else ')'}"
    kind = "an integer " if integer else "finite and " if finite else ""
    words = f"{kind}{bounds}{' ' + suffix if suffix else ''}{' or None' if none_ok else ''}"
    raise ValueError(f"{name} must be {words}, got {repr(value) if integer else value}")


def check_at_least(config: object, names: Iterable[str], least: int = 1) -> None:
    """:func:`check_range` ``>= least`` of each of the attributes ``names`` of ``config``, the first to fail
    raising (``None`` passes: where a field allows it)."""
    for name in names:
        value = getattr(config, name)
        if value is not None:
            check_range(name, value, low=least)


def check_real(name: str, value: object, *, positive: bool = False) -> float:
    """``value`` as a ``float`` if it is a finite real number, ``> 0`` when ``positive`` else ``>= 0``.

    Raises:
        TypeError: not a real number (a bool, a tensor, a string, a class...).
        ValueError: NaN, infinite, or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    check_range(name, value, low=0, low_inclusive=not positive, finite=True)
    return value
