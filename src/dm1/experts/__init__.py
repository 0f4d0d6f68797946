"""Scripted robosuite experts that write robomimic-format demonstrations.

* :class:`ExpertConfig` — the diversity knobs (multimodal by default).
* :func:`make_expert` — the expert of a task; :class:`Expert` its interface (``reset(rng)``, ``act(obs)``).
* :func:`collect` / ``python -m dm1.experts`` — parallel collection into a robomimic HDF5 file.
* :func:`demo_seed` / :func:`eval_seed` / :data:`EVAL_SEED_START` — disjoint demo and evaluation seeds.
"""

from dm1.experts.base import Expert
from dm1.experts.collect import CollectResult, CollectSpec, collect
from dm1.experts.config import ExpertConfig
from dm1.experts.envs import env_args, make_env, reset_with_seed
from dm1.experts.registry import EXPERTS, make_expert
from dm1.experts.rollout import Episode, run_episode
from dm1.experts.seeds import EVAL_SEED_START, demo_seed, eval_seed

__all__ = [
    "EVAL_SEED_START",
    "EXPERTS",
    "CollectResult",
    "CollectSpec",
    "Episode",
    "Expert",
    "ExpertConfig",
    "collect",
    "demo_seed",
    "env_args",
    "eval_seed",
    "make_env",
    "make_expert",
    "reset_with_seed",
    "run_episode",
]
