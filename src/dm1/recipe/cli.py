"""The command line of every recipe file: ``main(RECIPE)`` parses the overrides and runs the recipe."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

import torch

from dm1.cli.errors import one_line_errors
from dm1.cli.types import (
    add_memory_budget_flag,
    at_least,
    default_device,
    default_threads,
    device_name,
    task_name,
)
from dm1.data.errors import DatasetError
from dm1.recipe import runner
from dm1.recipe.config import PARTS, Recipe, field_named
from dm1.utils.dataclass_flags import add_field_flags, apply_naming_the_flag, flag_of, given_fields

__all__ = ["add_recipe_flags", "configure", "given_recipe_fields", "main"]


def _parser(recipe: Recipe) -> argparse.ArgumentParser:
    """The run's own flags, then one flag per recipe field (generated from the config dataclasses,
    :mod:`dm1.utils.dataclass_flags`), grouped by part."""
    p = argparse.ArgumentParser(
        description=f"dm1 recipe {recipe.name}: {recipe.objective.objective} on {recipe.task}. "
        "Every recipe field is a flag; its default is the recipe's (before --task and --quick)."
    )
    p.add_argument("--task", type=task_name, default=None, help=f"task (default {recipe.task})")
    p.add_argument("--quick", action="store_true", help=f"small CPU budget: {recipe.quick}")
    p.add_argument("--out", default=None, help="output folder (default runs/<name>_<task>)")
    p.add_argument("--data-dir", default="data", help="demonstration cache (default data/)")
    p.add_argument(
        "--device",
        type=device_name,
        default=default_device(),
        help=f"where training runs (default here: {default_device()}; cuda when available); evaluation runs on the CPU",
    )
    p.add_argument(
        "--threads",
        type=at_least(1),
        default=None,
        help=f"torch threads for training (default: OMP_NUM_THREADS if set, else every core: here {default_threads()}); "
        "evaluation runs one thread per env",
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="PATH",
        help="train on this robomimic HDF5 file or LeRobotDataset v3 folder (all its demos) instead of "
        "generating demonstrations",
    )
    p.add_argument(
        "--allow-outside-links",
        action="store_true",
        help="let --data read HDF5 external links and virtual datasets into other files, or a folder's "
        "symbolic links out of it (refused by default)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from <out>/checkpoint.pt (an error if it is missing or from another configuration)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run in --out (without it, an --out holding a checkpoint is refused)",
    )
    p.add_argument(
        "--init-from",
        default=None,
        metavar="CHECKPOINT",
        help="start a new run from the weights of CHECKPOINT (fresh optimizer, step 0; any configuration)",
    )
    add_memory_budget_flag(p)
    add_recipe_flags(p, recipe)
    return p


def add_recipe_flags(
    parser: argparse.ArgumentParser,
    recipe: Recipe,
    exclude: Sequence[str] = (),
    default_text: str | None = None,
) -> None:
    """One flag per field of ``recipe``'s parts but ``exclude``, in a group per part
    (:func:`dm1.utils.dataclass_flags.add_field_flags`)."""
    for part in PARTS:
        instance = getattr(recipe, part)
        names = [f.name for f in fields(instance) if flag_of(f) and f.name not in exclude]
        add_field_flags(parser.add_argument_group(f"recipe: {part}"), instance, names, default_text)


def given_recipe_fields(args: argparse.Namespace, recipe: Recipe) -> dict:
    """The recipe fields the command line ``args`` gave, by name."""
    return {k: v for part in PARTS for k, v in given_fields(args, getattr(recipe, part)).items()}


def _apply_overrides(recipe: Recipe, args: argparse.Namespace) -> Recipe:
    from dm1.recipe.presets import on_task

    if args.task is not None:
        recipe = on_task(recipe, args.task)
    if args.quick:
        recipe = recipe.with_(**recipe.quick)
    given = given_recipe_fields(args, recipe)
    flags = {name: flag_of(field_named(recipe, name)) for name in given}
    return apply_naming_the_flag(recipe.with_, given, flags)


def configure(recipe: Recipe, argv: Sequence[str] | None = None) -> tuple[Recipe, argparse.Namespace]:
    """``recipe`` with the command-line overrides of ``argv`` applied, and the parsed arguments."""
    parser = _parser(recipe)
    args = parser.parse_args(argv)
    if args.resume and args.init_from:
        parser.error("--resume continues a run, --init-from starts one from other weights: give one")
    if args.resume and args.overwrite:
        parser.error("--resume continues the run in --out, --overwrite replaces it: give one")
    if args.init_from and not Path(args.init_from).is_file():
        parser.error(f"--init-from: no checkpoint file {args.init_from}")
    if args.data is not None:
        if not (Path(args.data).is_file() or Path(args.data).is_dir()):
            parser.error(f"--data: no file or LeRobotDataset folder {args.data}")
        if "demos" in vars(args):
            parser.error("--data trains on every demo of the file: leave out --demos")
    try:
        recipe = _apply_overrides(recipe, args)
    except ValueError as err:
        parser.error(str(err))
    if "alpha" in vars(args) and recipe.objective.dispersion is None:
        parser.error(f"--alpha: recipe {recipe.name!r} has no dispersion to weigh (--dispersion names one)")
    if args.data is not None:
        try:
            image = recipe.data.obs == "image"
            runner.check_demonstrations(
                Path(args.data),
                recipe.task,
                recipe.data.obs,
                allow_outside_links=args.allow_outside_links,
                cameras=recipe.data.cameras if image else (),
                image_size=recipe.data.image_size,
            )
        except DatasetError as err:
            parser.error(f"--data: {err}")
    return recipe, args


def main(recipe: Recipe, argv: Sequence[str] | None = None) -> list[dict]:
    """Command-line entry of a recipe file."""
    recipe, args = configure(recipe, argv)
    torch.set_num_threads(args.threads or default_threads())
    out = Path(args.out) if args.out else Path("runs") / f"{recipe.name}_{recipe.task}"
    init_from = Path(args.init_from) if args.init_from else None
    data = Path(args.data) if args.data else None
    with one_line_errors(recipe.name):
        return runner.run(
            recipe,
            out,
            Path(args.data_dir),
            resume=args.resume,
            init_from=init_from,
            data=data,
            device=args.device,
            overwrite=args.overwrite,
            allow_outside_links=args.allow_outside_links,
        )
