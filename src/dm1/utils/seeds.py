"""The one boundary between demonstration and evaluation seeds.

Demonstration scene seeds lie in ``[0, EVAL_SEED_OFFSET)`` (:func:`dm1.experts.demo_seed`); evaluation env
seeds are ``>= EVAL_SEED_OFFSET`` (:func:`dm1.eval.eval_base_seed`), so no evaluation scene sequence
starts from a demonstration's seed.
"""

__all__ = ["EVAL_SEED_OFFSET"]

EVAL_SEED_OFFSET = 1_000_000
"""Smallest evaluation env seed; demonstration seeds lie below it."""
