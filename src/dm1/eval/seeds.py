"""The evaluation seed convention shared with ``dm1.experts``.

Demonstrations use env seeds in ``[0, EVAL_SEED_OFFSET)``; evaluation uses seeds ``>= EVAL_SEED_OFFSET``,
so no evaluation scene sequence starts from a demonstration seed. An evaluation with seed ``s`` and
``n`` envs seeds env ``i`` with ``EVAL_SEED_OFFSET + s * EVAL_SEED_STRIDE + i``: evaluations with
different ``s`` never share an env seed.
"""

from __future__ import annotations

from dm1.utils.checks import check_range
from dm1.utils.seeds import EVAL_SEED_OFFSET

__all__ = ["DEFAULT_EVAL_SEED", "EVAL_SEED_OFFSET", "EVAL_SEED_STRIDE", "eval_base_seed"]

DEFAULT_EVAL_SEED = 100
"""The evaluation seed of ``dm1-eval``, :class:`~dm1.eval.EvalSetup` and the recipes' ``eval_seed`` unless
one is given: the same scenes whichever of them scores a policy."""

EVAL_SEED_STRIDE = 1_000
"""Env seeds reserved per evaluation seed (the most envs one evaluation may run)."""


def eval_base_seed(seed: int, num_envs: int) -> int:
    """The seed of env 0 of an evaluation with ``seed`` (env ``i`` gets this plus ``i``)."""
    check_range("evaluation seed", seed, low=0)
    check_range("num_envs", num_envs, low=1, high=EVAL_SEED_STRIDE)
    return EVAL_SEED_OFFSET + seed * EVAL_SEED_STRIDE
