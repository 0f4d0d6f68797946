"""``import_robosuite()``: robosuite imported the way dm1 needs it (offscreen GL, quiet logs).

robosuite logs several warnings per environment it builds (controller parts a Panda does not have) and
an INFO line per controller config; with parallel workers and many episodes they bury the output. dm1
keeps robosuite's errors only, unless ``DM1_ROBOSUITE_LOG_LEVEL`` (e.g. ``INFO``) says otherwise.
Offscreen rendering defaults to ``MUJOCO_GL=egl`` (works on CPU with Mesa), unless already set.
"""

from __future__ import annotations

import logging
import os

__all__ = ["import_robosuite"]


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
