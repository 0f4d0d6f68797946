"""Flow and diffusion objectives and dispersive regularizers (TensorDict in, TensorDict out; torchrl ``LossModule``).

Objectives return ``loss_<name>`` (and ``loss_dispersive`` with a :class:`Dispersion`) plus detached
diagnostics; torchrl's convention is to optimise the sum of the ``loss_*`` entries.
"""

from dm1.losses.ddpm import DDPMLoss
from dm1.losses.dispersion_hooks import Dispersion, FeatureStore
from dm1.losses.dispersive_regularizers import Covariance, DispersiveLoss, Hinge, InfoNCECosine, InfoNCEL2
from dm1.losses.flow_base import FlowLoss
from dm1.losses.meanflow import MeanFlowLoss, meanflow_target
from dm1.losses.reflow import ReFlowLoss
from dm1.losses.registry import (
    OBJECTIVES,
    REGULARIZERS,
    RENAMED_OBJECTIVES,
    check_objective_options,
    objective_options,
)
from dm1.losses.shortcut import ShortCutLoss, shortcut_target
from dm1.losses.time_sampling import LogitNormal, TimeSampler, Uniform, as_time_sampler, sample_interval

__all__ = [
    "OBJECTIVES",
    "REGULARIZERS",
    "RENAMED_OBJECTIVES",
    "Covariance",
    "DDPMLoss",
    "Dispersion",
    "DispersiveLoss",
    "FeatureStore",
    "FlowLoss",
    "Hinge",
    "InfoNCECosine",
    "InfoNCEL2",
    "LogitNormal",
    "MeanFlowLoss",
    "ReFlowLoss",
    "ShortCutLoss",
    "TimeSampler",
    "Uniform",
    "as_time_sampler",
    "check_objective_options",
    "meanflow_target",
    "objective_options",
    "sample_interval",
    "shortcut_target",
]
