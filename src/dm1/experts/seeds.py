"""Seed scheme: demonstration seeds and evaluation seeds never overlap.

* Demonstrations use scene seeds in ``[0, EVAL_SEED_OFFSET)`` = ``[0, 10**6)``:
  ``demo_seed(base_seed, episode) = base_seed * EPISODES_PER_BASE + episode`` with ``base_seed`` in
  ``[0, 100)`` and ``episode`` in ``[0, 10**4)``.
* Evaluation uses env seeds ``>= EVAL_SEED_OFFSET`` (:mod:`dm1.utils.seeds`; the scheme is
  :func:`dm1.eval.eval_base_seed`).

The scene seed reseeds robosuite's generator before ``reset()`` (object placement, initial joint noise);
the expert draws its own knobs from an independent stream of the same seed (see :func:`expert_rng`).
"""

from __future__ import annotations

import numpy as np

from dm1.utils.checks import check_range
from dm1.utils.seeds import EVAL_SEED_OFFSET

__all__ = ["EPISODES_PER_BASE", "demo_seed", "expert_rng"]

EPISODES_PER_BASE = 10**4
_NUM_BASES = EVAL_SEED_OFFSET // EPISODES_PER_BASE


def _seed(base_seed: int, episode: int) -> int:
    check_range("base_seed", base_seed, low=0, high=_NUM_BASES, high_inclusive=False)
    check_range("episode", episode, low=0, high=EPISODES_PER_BASE, high_inclusive=False)
    return base_seed * EPISODES_PER_BASE + episode


def demo_seed(base_seed: int, episode: int) -> int:
    """Scene seed of demonstration ``episode`` of a run seeded ``base_seed``; always ``< EVAL_SEED_OFFSET``."""
    return _seed(base_seed, episode)


def expert_rng(scene_seed: int) -> np.random.Generator:
    """The expert's generator for an episode: independent of robosuite's stream for the same seed."""
    return np.random.default_rng(np.random.SeedSequence([scene_seed, 0xE4]))
