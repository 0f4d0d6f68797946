"""robosuite environments for the experts: construction kwargs, per-episode reseeding, observation keys.

Built on the one robosuite wing the evaluation envs use too (:mod:`dm1.envs.robosuite_import`: constructor,
camera check, reseeding); observation modes :data:`~dm1.envs.robosuite_import.OBS_MODES`.
"""

from __future__ import annotations

import numpy as np

from dm1.envs.robosuite_import import (
    CONTROL_FREQ,
    OBS_MODES,
    make_robosuite,
    reseed,
    resolve_cameras,
    robosuite_kwargs,
)
from dm1.tasks import get_task
from dm1.utils.checks import check_range

__all__ = ["CONTROL_FREQ", "OBS_MODES", "env_args", "make_expert_env", "reset_with_seed"]


def env_args(
    task_name: str, obs: str = "low_dim", cameras: tuple[str, ...] = (), image_size: int = 84
) -> dict:
    """robomimic's ``env_args``: ``{"env_name", "type": 1, "env_kwargs"}``, JSON-serialisable.

    ``env_kwargs`` are the keyword arguments :func:`make_expert_env` passes to ``robosuite.make`` (besides
    ``hard_reset=True``, robosuite's default). ``obs="image"`` without cameras renders the task's first.
    """
    task = get_task(task_name)
    check_range("image_size", image_size, low=8, suffix="pixels")
    cameras = resolve_cameras(task, obs, cameras)
    kwargs = robosuite_kwargs(task, cameras, image_size, task.max_episode_steps)
    return {"env_name": task.env_name, "type": 1, "env_kwargs": kwargs}


def make_expert_env(task_name: str):
    """The experts' robosuite environment for ``task_name``: :func:`~dm1.envs.robosuite_import.make_robosuite`
    without cameras (the constructor of the evaluation envs too). Demonstrations get their images
    afterwards, rendered from the recorded states (:mod:`dm1.data.render_demos`)."""
    return make_robosuite(get_task(task_name))


def reset_with_seed(env, seed: int) -> dict[str, np.ndarray]:
    """Reset ``env`` to the scene of ``seed`` (:func:`~dm1.envs.robosuite_import.reseed`); returns the observation.

    The observation is recomputed after the reset: robosuite's ``reset()`` returns some entries zeroed
    (relative positions such as ``gripper_to_cube_pos``, and for Can even ``Can_pos``), which would make
    every demonstration's first frame differ from what the evaluation env (``dm1.envs``) observes.
    """
    reseed(env, seed)
    env.reset()
    return env._get_observations(force_update=True)
