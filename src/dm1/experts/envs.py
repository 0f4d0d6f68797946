"""robosuite environments for the experts: construction kwargs, per-episode reseeding, observation keys.

Observation modes: ``"low_dim"`` (the task's ``low_dim_keys``) and ``"image"`` (those plus
``<camera>_image`` for each requested camera, rendered offscreen with ``MUJOCO_GL=egl`` unless set).
"""

from __future__ import annotations

import numpy as np

from dm1.robosuite_import import CONTROL_FREQ, import_robosuite, robosuite_kwargs
from dm1.tasks import TaskSpec, get_task

__all__ = [
    "CONTROL_FREQ",
    "OBS_MODES",
    "dataset_key",
    "env_args",
    "make_env",
    "reset_with_seed",
    "validate_cameras",
]

OBS_MODES = ("low_dim", "image")


def dataset_key(robosuite_key: str) -> str:
    """robomimic's name for a robosuite observation key (``object-state`` is ``object``)."""
    return "object" if robosuite_key == "object-state" else robosuite_key


def validate_cameras(task: TaskSpec, cameras: tuple[str, ...]) -> None:
    """Raise ``ValueError`` naming the valid cameras if any of ``cameras`` is not one of ``task``'s."""
    unknown = [camera for camera in cameras if camera not in task.cameras]
    if unknown:
        raise ValueError(f"unknown camera(s) {unknown} for task {task.name!r}; valid: {list(task.cameras)}")


def env_args(
    task_name: str, obs: str = "low_dim", cameras: tuple[str, ...] = (), image_size: int = 84
) -> dict:
    """robomimic's ``env_args``: ``{"env_name", "type": 1, "env_kwargs"}``, JSON-serialisable.

    ``env_kwargs`` are exactly the keyword arguments :func:`make_env` passes to ``robosuite.make``.
    """
    task = get_task(task_name)
    if obs not in OBS_MODES:
        raise ValueError(f"unknown obs mode {obs!r}; valid: {list(OBS_MODES)}")
    if image_size < 8:
        raise ValueError(f"image_size must be >= 8 pixels, got {image_size}")
    images = obs == "image"
    if images and not cameras:
        raise ValueError(
            f"obs='image' needs at least one camera; valid for {task.name!r}: {list(task.cameras)}"
        )
    validate_cameras(task, cameras)
    kwargs = robosuite_kwargs(task, tuple(cameras) if images else (), image_size, task.max_episode_steps)
    return {"env_name": task.env_name, "type": 1, "env_kwargs": kwargs}


def make_env(task_name: str, obs: str = "low_dim", cameras: tuple[str, ...] = (), image_size: int = 84):
    """A robosuite environment for ``task_name`` built from :func:`env_args`."""
    args = env_args(task_name, obs, cameras, image_size)
    return import_robosuite().make(args["env_name"], **args["env_kwargs"])


def _reseed_sampler(sampler, rng: np.random.Generator) -> None:
    sampler.rng = rng
    for child in getattr(sampler, "samplers", {}).values():
        _reseed_sampler(child, rng)


def reset_with_seed(env, seed: int) -> dict[str, np.ndarray]:
    """Reset ``env`` to the scene of ``seed`` (object placement, sizes, joint noise); returns the observation.

    robosuite draws the scene from ``env.rng`` during ``reset()``, except that some tasks (PickPlace,
    NutAssembly) keep the placement sampler, and its generator, from their first model load: both are
    replaced by one generator seeded with ``seed``, so the scene is a function of ``seed`` alone.

    The observation is recomputed after the reset: robosuite's ``reset()`` returns some entries zeroed
    (relative positions such as ``gripper_to_cube_pos``, and for Can even ``Can_pos``), which would make
    every demonstration's first frame differ from what the evaluation env (``dm1.envs``) observes.
    """
    env.rng = np.random.default_rng(seed)
    if getattr(env, "placement_initializer", None) is not None:
        _reseed_sampler(env.placement_initializer, env.rng)
    env.reset()
    return env._get_observations(force_update=True)
