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

Modules moved in 0.2.0 keep their old import paths (and ``python -m`` names) for one release, with a
:class:`DeprecationWarning`: :data:`MOVED` lists them.
"""

from __future__ import annotations

from dm1.utils.deprecation import install_moved_module_finder

__version__ = "0.2.0"

#: old module path -> new one (its submodules follow: ``dm1.logging.topics`` -> ``dm1.rollout_log.topics``)
MOVED = {
    "dm1.atomic": "dm1.utils.atomic",
    "dm1.digest": "dm1.utils.digest",
    "dm1.seeds": "dm1.utils.seeds",
    "dm1.distributed": "dm1.utils.distributed",
    "dm1.cli_types": "dm1.cli.types",
    "dm1.cli_errors": "dm1.cli.errors",
    "dm1.run": "dm1.recipe.run_preset",
    "dm1.sweep": "dm1.recipe.sweep",
    "dm1.cli.run": "dm1.recipe.run_preset",
    "dm1.cli.sweep": "dm1.recipe.sweep",
    "dm1.tasks": "dm1.envs.tasks",
    "dm1.robosuite_import": "dm1.envs.robosuite_import",
    "dm1.normalize": "dm1.data.normalize",
    "dm1.demo": "dm1.toy.demo",
    "dm1.presets": "dm1.recipe.presets",
    "dm1.export": "dm1.deploy.export",
    "dm1.train.export": "dm1.train.inference_checkpoint",
    "dm1.losses.dispersive": "dm1.losses.dispersive_regularizers",
    "dm1.losses.dispersion": "dm1.losses.dispersion_hooks",
    "dm1.logging": "dm1.rollout_log",
}

install_moved_module_finder(MOVED)
