"""robosuite the way dm1 uses it: ``import_robosuite()`` (offscreen GL, quiet logs) and
``robosuite_kwargs()``, the one set of ``robosuite.make`` arguments shared by the experts (and the
``env_args`` they write into datasets) and the evaluation environments.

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

from dm1.tasks import TaskSpec

__all__ = ["CONTROL_FREQ", "import_robosuite", "robosuite_kwargs"]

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
    images = bool(cameras)
    controller = import_robosuite().load_composite_controller_config(controller="BASIC", robot=task.robots[0])
    return {
        "robots": list(task.robots),
        "controller_configs": controller,
        "control_freq": CONTROL_FREQ,
        "horizon": horizon,
        "has_renderer": False,
        "has_offscreen_renderer": images,
        "use_camera_obs": images,
        "use_object_obs": True,
        "reward_shaping": False,
        "ignore_done": False,
        "camera_names": list(cameras),
        "camera_heights": image_size,
        "camera_widths": image_size,
        **dict(task.env_kwargs),
    }
