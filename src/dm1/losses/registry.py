"""The named objectives and dispersive regularizers, and the options each objective accepts.

One table for recipes, the sweep and the toy: an objective name (``"meanflow"``, ``"shortcut"``, ``"reflow"``,
``"ddpm"``: the class's ``loss_name``, so the objective ``"meanflow"`` logs ``loss_meanflow``) selects an objective
class, which names its own sampler (``default_sampler``) and takes its own options as keyword
arguments (``MeanFlowLoss(net, adaptive_p=..., jvp=...)``); :func:`objective_options` lists them, so a
configuration can be checked before anything is built.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping

from dm1.losses.ddpm import DDPMLoss
from dm1.losses.dispersive_regularizers import Covariance, DispersiveLoss, Hinge, InfoNCECosine, InfoNCEL2
from dm1.losses.flow_base import FlowLoss
from dm1.losses.meanflow import MeanFlowLoss
from dm1.losses.reflow import ReFlowLoss
from dm1.losses.shortcut import ShortCutLoss

__all__ = ["OBJECTIVES", "REGULARIZERS", "RENAMED_OBJECTIVES", "check_objective_options", "objective_options"]

#: objective name (the class's ``loss_name``) -> objective class
OBJECTIVES: dict[str, type[FlowLoss]] = {
    cls.loss_name: cls for cls in (MeanFlowLoss, ShortCutLoss, ReFlowLoss, DDPMLoss)
}
#: the objective names that checkpoints written before 2026-12-25 (dm1 0.x) store -> their names now
RENAMED_OBJECTIVES: dict[str, str] = {"mf": "meanflow", "sc": "shortcut", "rf": "reflow", "dp": "ddpm"}
#: regularizer name -> dispersive loss class
REGULARIZERS: dict[str, type[DispersiveLoss]] = {
    "infonce_l2": InfoNCEL2,
    "infonce_cos": InfoNCECosine,
    "hinge": Hinge,
    "covariance": Covariance,
}
#: constructor arguments every objective takes that are wiring, not options of the objective
_WIRING = frozenset({"dispersion"})


def objective_options(objective: str) -> dict[str, object]:
    """The keyword options of objective ``objective`` (a key of :data:`OBJECTIVES`) with their defaults
    (``dispersion`` excluded)."""
    if objective not in OBJECTIVES:
        now = f" (now {RENAMED_OBJECTIVES[objective]!r})" if objective in RENAMED_OBJECTIVES else ""
        raise ValueError(f"unknown objective {objective!r}{now}; choose from {sorted(OBJECTIVES)}")
    params = inspect.signature(OBJECTIVES[objective]).parameters.values()
    return {p.name: p.default for p in params if p.kind is p.KEYWORD_ONLY and p.name not in _WIRING}


def check_objective_options(objective: str, options: Mapping[str, object]) -> None:
    """``ValueError`` naming every key of ``options`` that objective ``objective`` does not take."""
    known = objective_options(objective)
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(
            f"{OBJECTIVES[objective].__name__} (objective {objective!r}) takes no option(s) {unknown}; "
            f"its options: {sorted(known)}"
        )
