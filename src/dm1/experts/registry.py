"""Task name -> its scripted expert (:attr:`dm1.tasks.TaskSpec.expert`)."""

from __future__ import annotations

from dm1.experts.base import Expert
from dm1.experts.config import ExpertConfig
from dm1.tasks import get_task

__all__ = ["make_expert"]


def make_expert(task_name: str, env, config: ExpertConfig | None = None) -> Expert:
    """The expert of task ``task_name`` acting in ``env`` (``KeyError`` listing valid tasks if unknown)."""
    return get_task(task_name).expert_class()(env, config)
