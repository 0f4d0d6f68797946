"""Confidence interval of a success rate."""

from __future__ import annotations

import math

from dm1.utils.checks import check_range

__all__ = ["wilson_interval"]


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion with ``k`` successes in ``n`` trials.

    ``z = 1.96`` gives the 95% interval. Unlike the normal approximation it stays inside ``[0, 1]`` and
    is not degenerate at ``k = 0`` or ``k = n``.
    """
    check_range("n", n, low=1)
    check_range("k", k, low=0, high=n, high_name="n")
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # exact at the boundaries (the closed forms are 0 and 1 there; floating point may miss them)
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi
