"""Recipes: a :class:`Recipe` (configuration in five parts, :mod:`dm1.recipe.config`), the stages that run
it (:mod:`dm1.recipe.runner`), the ``--resume`` checks (:mod:`dm1.recipe.resume`) and the command line of
every recipe file (:mod:`dm1.recipe.cli`: ``main(RECIPE)``).

A recipe file is ``main(preset(name, task))`` (:mod:`dm1.recipe.presets`); ``main`` parses the command-line
overrides (every recipe field is a flag, and ``--task --quick --data --out ...``) and runs
:func:`run`: demonstrations -> training -> evaluation per NFE -> MCAP -> table.
"""

from dm1.recipe.cli import configure, main
from dm1.recipe.config import (
    QUICK_IMAGE,
    QUICK_LOW_DIM,
    DataConfig,
    EvalConfig,
    ObjectiveConfig,
    Recipe,
    TrainConfig,
    VelocityNetConfig,
)
from dm1.recipe.resume import RESUMABLE_CHANGES, RecipeError, check_resume
from dm1.recipe.runner import (
    demonstrations,
    eval_paths,
    load_dataset,
    log_config,
    objective,
    policy_spec,
    print_table,
    run,
    run_or_collect,
    train_policy,
)

__all__ = [
    "QUICK_IMAGE",
    "QUICK_LOW_DIM",
    "RESUMABLE_CHANGES",
    "DataConfig",
    "EvalConfig",
    "ObjectiveConfig",
    "Recipe",
    "RecipeError",
    "TrainConfig",
    "VelocityNetConfig",
    "check_resume",
    "configure",
    "demonstrations",
    "eval_paths",
    "load_dataset",
    "log_config",
    "main",
    "objective",
    "policy_spec",
    "print_table",
    "run",
    "run_or_collect",
    "train_policy",
]
