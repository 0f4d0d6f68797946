"""Probability paths between data and noise; the objectives (:mod:`dm1.losses`) and the measurements
(:mod:`dm1.metrics`) both draw their training points from here. See ``docs/conventions.md``."""

from dm1.paths.diffusion import BETA_SCHEDULES, DiffusionSchedule
from dm1.paths.linear import conditional_velocity, interpolate

__all__ = ["BETA_SCHEDULES", "DiffusionSchedule", "conditional_velocity", "interpolate"]
