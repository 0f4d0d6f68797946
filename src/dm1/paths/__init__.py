"""Probability paths between data and noise; the objectives (:mod:`dm1.losses`) and the analysis
(:mod:`dm1.analysis`) both draw their training points from here. See ``docs/conventions.md``."""

from dm1.paths.linear import conditional_velocity, interpolate

__all__ = ["conditional_velocity", "interpolate"]
