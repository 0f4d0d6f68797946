"""robosuite the way dm1 uses it, one wing for the experts and the evaluation envs: ``import_robosuite()``
(offscreen GL, quiet logs), ``resolve_cameras()`` (the one observation-mode and camera check),
``robosuite_kwargs()`` (the one set of ``robosuite.make`` arguments, also the ``env_args`` the experts write
into datasets), ``make_robosuite()`` (the one constructor) and ``reseed()`` (the one way a scene is drawn
from a seed).

robosuite logs several warnings per environment it builds (controller parts a Panda does not have) and
an INFO line per controller config; with parallel workers and many episodes they bury the output. dm1
keeps robosuite's errors only, unless ``DM1_ROBOSUITE_LOG_LEVEL`` (e.g. ``INFO``) says otherwise.
Offscreen rendering defaults to ``MUJOCO_GL=egl`` (works on CPU with Mesa), unless already set.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from dm1.tasks import TaskSpec

__all__ = [
    "CONTROL_FREQ",
    "OBS_MODES",
    "camera_kwargs",
    "import_robosuite",
    "make_robosuite",
    "reseed",
    "resolve_cameras",
    "robosuite_kwargs",
]

OBS_MODES = ("low_dim", "image")
"""``"low_dim"``: the task's ``low_dim_keys``; ``"image"``: ``<camera>_image`` per camera plus the arms'
proprioception (:meth:`~dm1.tasks.TaskSpec.observation_keys`)."""

CONTROL_FREQ = 20
"""Control steps per second (robomimic's setting)."""


def _at_or_above_threshold(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.getLevelName(os.environ.get("DM1_ROBOSUITE_LOG_LEVEL", "ERROR"))


def import_robosuite():
    """The ``robosuite`` module, with ``MUJOCO_GL`` defaulted and its logger quietened.

    A filter rather than a level: robosuite resets its logger's level when it is first imported, and
    logs its import-time warnings right after.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    logger = logging.getLogger("robosuite_logs")
    if _at_or_above_threshold not in logger.filters:
        logger.addFilter(_at_or_above_threshold)
    import robosuite

    return robosuite


def robosuite_kwargs(task: TaskSpec, cameras: Sequence[str], image_size: int, horizon: int) -> dict[str, Any]:
    """Keyword arguments of ``robosuite.make(task.env_name, ...)``: Panda arms with the ``BASIC`` composite
    controller (OSC pose deltas) at :data:`CONTROL_FREQ`, sparse reward, offscreen rendering of
    ``cameras`` only (none: low-dim observations only). JSON-serialisable (robomimic ``env_kwargs``)."""
    controller = import_robosuite().load_composite_controller_config(controller="BASIC", robot=task.robots[0])
    return {
        "robots": list(task.robots),
        "controller_configs": controller,
        "control_freq": CONTROL_FREQ,
        "horizon": horizon,
        "has_renderer": False,
        "use_object_obs": True,
        "reward_shaping": False,
        "ignore_done": False,
        **camera_kwargs(cameras, image_size),
        **dict(task.env_kwargs),
    }


def camera_kwargs(cameras: Sequence[str], image_size: int) -> dict[str, Any]:
    """The camera part of :func:`robosuite_kwargs`: robosuite's offscreen camera observations of
    ``cameras`` at ``image_size`` pixels (none: off). Also what a rendered demonstration file records in
    its ``env_args`` (:mod:`dm1.data.render_demos`)."""
    return {
        "has_offscreen_renderer": bool(cameras),
        "use_camera_obs": bool(cameras),
        "camera_names": list(cameras),
        "camera_heights": image_size,
        "camera_widths": image_size,
    }


def resolve_cameras(task: TaskSpec, obs: str, cameras: Sequence[str] | None = None) -> tuple[str, ...]:
    """The cameras to render for observation mode ``obs``: none for ``"low_dim"`` (asking for some is an
    error), ``cameras`` or the task's first camera for ``"image"``. ``ValueError`` naming the valid modes
    or cameras otherwise."""
    if obs not in OBS_MODES:
        raise ValueError(f"unknown observation mode {obs!r}; valid: {list(OBS_MODES)}")
    if obs == "low_dim":
        if cameras:
            raise ValueError(f"cameras {list(cameras)} need obs='image' (got obs='low_dim')")
        return ()
    cameras = tuple(cameras) if cameras else task.cameras[:1]
    unknown = [c for c in cameras if c not in task.cameras]
    if unknown:
        raise ValueError(f"unknown camera(s) {unknown} for task {task.name!r}; valid: {list(task.cameras)}")
    return cameras


def make_robosuite(
    task: TaskSpec,
    cameras: Sequence[str] = (),
    image_size: int = 84,
    max_episode_steps: int | None = None,
    *,
    seed: int | None = None,
):
    """``robosuite.make`` of ``task`` with :func:`robosuite_kwargs` (episode limit: the task's by default).

    The one constructor of experts and evaluation envs alike. The model is reloaded at every reset
    (robosuite's default ``hard_reset=True``): model-level randomness such as Lift's cube size is redrawn
    per episode from the scene generator, so a demonstration and an evaluation episode of the same scene
    seed start from the same state (:func:`reseed`).
    """
    limit = task.max_episode_steps if max_episode_steps is None else max_episode_steps
    return import_robosuite().make(
        task.env_name,
        **robosuite_kwargs(task, tuple(cameras), image_size, limit),
        hard_reset=True,
        seed=seed,
    )


def _point_samplers_at(sampler, rng: np.random.Generator) -> None:
    sampler.rng = rng
    for child in getattr(sampler, "samplers", {}).values():
        _point_samplers_at(child, rng)


def reseed(env, seed: int) -> None:
    """Make the scene of ``env``'s next ``reset()`` a function of ``seed`` alone.

    robosuite draws the scene (model-level randomness at the reload, placement, joint noise) from
    ``env.rng``; some tasks (PickPlace, NutAssembly) keep their placement sampler, and the generator it
    holds, from the first model load. ``env.rng`` is set to the state of ``np.random.default_rng(seed)``
    in place and every placement sampler is pointed at it.
    """
    env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
    if getattr(env, "placement_initializer", None) is not None:
        _point_samplers_at(env.placement_initializer, env.rng)
