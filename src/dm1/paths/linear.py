"""The linear (rectified-flow) path, dm1's one time convention: data at ``t = 0``, noise at ``t = 1``,

    x_t = (1 - t) a + t eps,        v = dx_t/dt = eps - a.

``a`` is a normalised action chunk ``[B, H, A]``, ``eps`` Gaussian noise of the same shape, ``t`` the
per-sample time ``[B]``. A velocity network ``u(x_t, r, t, obs)`` regresses the *average* velocity over
``[r, t]``; at ``r = t`` its target is :func:`conditional_velocity`.
"""

from __future__ import annotations

from torch import Tensor

__all__ = ["conditional_velocity", "interpolate"]


def interpolate(action: Tensor, noise: Tensor, t: Tensor) -> Tensor:
    """``x_t = (1 - t) a + t eps`` for ``action``, ``noise`` ``[B, ...]`` and times ``t`` ``[B]``."""
    tt = t.reshape(-1, *([1] * (action.ndim - 1)))
    return (1 - tt) * action + tt * noise


def conditional_velocity(action: Tensor, noise: Tensor) -> Tensor:
    """``v = dx_t/dt = eps - a``, the same at every ``t`` of the path (``[B, ...]``)."""
    return noise - action
