"""Task name -> expert class."""

from __future__ import annotations

from dm1.envs.tasks import get_task
from dm1.experts.base import Expert
from dm1.experts.can import CanExpert
from dm1.experts.config import ExpertConfig
from dm1.experts.lift import LiftExpert
from dm1.experts.square import SquareExpert
from dm1.experts.transport import TransportExpert

__all__ = ["EXPERTS", "make_expert"]

EXPERTS: dict[str, type[Expert]] = {
    "lift": LiftExpert,
    "can": CanExpert,
    "square": SquareExpert,
    "transport": TransportExpert,
}


def make_expert(task_name: str, env, config: ExpertConfig | None = None) -> Expert:
    """The expert for ``task_name`` acting in ``env`` (``KeyError`` listing valid tasks if unknown)."""
    get_task(task_name)
    try:
        return EXPERTS[task_name](env, config)
    except KeyError:
        raise KeyError(f"no expert for task {task_name!r}; experts exist for {sorted(EXPERTS)}") from None
