"""Seed scheme: demonstration seeds and evaluation seeds never overlap.

* Demonstrations use scene seeds in ``[0, EVAL_SEED_START)`` = ``[0, 10**6)``:
  ``demo_seed(base_seed, episode) = base_seed * EPISODES_PER_BASE + episode`` with ``base_seed`` in
  ``[0, 100)`` and ``episode`` in ``[0, 10**4)``.
* Evaluation uses scene seeds ``>= EVAL_SEED_START``: ``eval_seed(base_seed, episode)`` is the same
  formula shifted by ``EVAL_SEED_START``.

The scene seed reseeds robosuite's generator before ``reset()`` (object placement, initial joint noise);
the expert draws its own knobs from an independent stream of the same seed (see :func:`expert_rng`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["EPISODES_PER_BASE", "EVAL_SEED_START", "demo_seed", "eval_seed", "expert_rng"]

EVAL_SEED_START = 10**6
EPISODES_PER_BASE = 10**4
_NUM_BASES = EVAL_SEED_START // EPISODES_PER_BASE


def _seed(base_seed: int, episode: int) -> int:
    if not 0 <= base_seed < _NUM_BASES:
        raise ValueError(f"base_seed must be in [0, {_NUM_BASES}), got {base_seed}")
    if not 0 <= episode < EPISODES_PER_BASE:
        raise ValueError(f"episode must be in [0, {EPISODES_PER_BASE}), got {episode}")
    return base_seed * EPISODES_PER_BASE + episode


def demo_seed(base_seed: int, episode: int) -> int:
    """Scene seed of demonstration ``episode`` of a run seeded ``base_seed``; always ``< EVAL_SEED_START``."""
    return _seed(base_seed, episode)


def eval_seed(base_seed: int, episode: int) -> int:
    """Scene seed of evaluation ``episode`` of a run seeded ``base_seed``; always ``>= EVAL_SEED_START``."""
    return EVAL_SEED_START + _seed(base_seed, episode)


def expert_rng(scene_seed: int) -> np.random.Generator:
    """The expert's generator for an episode: independent of robosuite's stream for the same seed."""
    return np.random.default_rng(np.random.SeedSequence([scene_seed, 0xE4]))
