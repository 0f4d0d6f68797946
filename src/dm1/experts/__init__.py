"""Scripted robosuite experts that write robomimic-format demonstrations.

* :class:`ExpertConfig` — the diversity knobs (multimodal by default).
* :func:`make_expert` — the expert of a task; :class:`Expert` its interface (``reset(rng)``, ``act(obs)``).
* :func:`collect` / ``python -m dm1.experts`` — parallel collection into a robomimic HDF5 file.
* :func:`demo_seed` — demonstration seeds, all below :data:`dm1.utils.seeds.EVAL_SEED_OFFSET` (evaluation's).
"""

from dm1.experts.base import Expert
from dm1.experts.collect import CollectResult, CollectSpec, collect
from dm1.experts.config import ExpertConfig
from dm1.experts.envs import env_args, make_expert_env, reset_with_seed
from dm1.experts.registry import make_expert
from dm1.experts.rollout import ExpertEpisode, run_episode
from dm1.experts.seeds import demo_seed

__all__ = [
    "CollectResult",
    "CollectSpec",
    "Expert",
    "ExpertConfig",
    "ExpertEpisode",
    "collect",
    "demo_seed",
    "env_args",
    "make_expert",
    "make_expert_env",
    "reset_with_seed",
    "run_episode",
]
