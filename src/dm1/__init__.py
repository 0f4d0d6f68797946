"""dm1: MeanFlow with dispersive regularization for one-step robot policies, as torchrl pieces.

Packages (import what you need; nothing heavy is imported here):

- :mod:`dm1.losses`: flow objectives (``MeanFlowLoss``, ``ShortCutLoss``, ``ReFlowLoss``) and
  dispersive regularizers (``InfoNCEL2``, ``InfoNCECosine``, ``Hinge``, ``Covariance``) with the
  ``Dispersion`` hook that puts them on named layers.
- :mod:`dm1.paths`: the linear flow path (interpolation, velocity target) the objectives train on.
- :mod:`dm1.samplers`: multi-step samplers (``MeanFlowSampler``, ``EulerSampler``, ``ShortCutSampler``).
- :mod:`dm1.nn`: embeddings, velocity trunks, observation encoders, ``FlowPolicy`` and ``PolicySpec``.
- :mod:`dm1.data`, :mod:`dm1.train`, :mod:`dm1.envs`, :mod:`dm1.eval`, :mod:`dm1.experts`,
  :mod:`dm1.rollout_log`, :mod:`dm1.recipe`, :mod:`dm1.deploy`, :mod:`dm1.zoo`: demonstrations to
  replay buffer, trainer, robosuite envs, evaluation, scripted experts, MCAP logs, recipes and presets,
  export, pretrained policies.
- :mod:`dm1.metrics`, :mod:`dm1.toy`, :mod:`dm1.cli`, :mod:`dm1.utils`: measurements of trained
  policies (fit, embedding collapse), the 2-D toy, the command lines, shared helpers.

The study programs that produced ``docs/results.md`` live in the repository's ``studies/`` folder, not here.

See ``docs/conventions.md`` for the time convention, shapes and key names.
"""

from __future__ import annotations

import os

#: OpenMP's threads wait for work by spinning, and beside another busy process a spinning thread takes the
#: core that its team's other thread needs: a 2-thread training kept 0.28 of its alone step rate beside
#: one busy loop here, and keeps 0.80 with sleeping waits (docs/results.md, "Training beside another
#: process"). dm1 asks for sleeping waits unless the user chose (this must run before torch loads
#: OpenMP: import dm1 first, as its commands and recipes do).
if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"

__version__ = "0.2.0"
