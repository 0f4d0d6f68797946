"""The robosuite tasks dm1 knows, each in one module of this package (its environment settings,
observation layout, expert and recipe defaults: :class:`~dm1.tasks.spec.TaskSpec`).

A new task is a module here defining ``TASK``, its name in :data:`_MODULES`, and its expert in
:mod:`dm1.experts`; the envs, experts, demonstrations, recipes, MCAP logs and tests take it from
:data:`TASKS`.
"""

from __future__ import annotations

from difflib import get_close_matches
from importlib import import_module

from dm1.tasks.spec import (
    ACTION_DIM_PER_ARM,
    OBJECT_STATE_KEY,
    PROPRIO_DIM_PER_ARM,
    ObjectStateLayout,
    TaskRecipes,
    TaskSpec,
)

__all__ = [
    "ACTION_DIM_PER_ARM",
    "OBJECT_STATE_KEY",
    "PROPRIO_DIM_PER_ARM",
    "TASKS",
    "ObjectStateLayout",
    "TaskRecipes",
    "TaskSpec",
    "get_task",
]

#: the task modules of this package, in the order ``TASKS`` lists them
_MODULES = ("lift", "can", "square", "transport", "stack")

TASKS: dict[str, TaskSpec] = {
    spec.name: spec for spec in (import_module(f"{__name__}.{module}").TASK for module in _MODULES)
}


def get_task(name: str) -> TaskSpec:
    """The :class:`TaskSpec` called ``name``; a ``KeyError`` suggesting the closest name otherwise."""
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        close = get_close_matches(str(name), list(TASKS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise KeyError(f"unknown task {name!r}{hint}; valid tasks: {sorted(TASKS)}") from None
