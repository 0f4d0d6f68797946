"""The command line of every recipe file: ``main(RECIPE)`` parses the overrides and runs the recipe."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import torch

from dm1.cli.errors import one_line_errors
from dm1.cli.types import (
    at_least,
    default_device,
    default_threads,
    device_name,
    positive_seconds,
    task_name,
    weight,
)
from dm1.data.errors import DatasetError
from dm1.recipe import runner
from dm1.recipe.config import Recipe

__all__ = ["configure", "main"]


def _parser(recipe: Recipe) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=f"dm1 recipe {recipe.name}: {recipe.objective.method} on {recipe.task}"
    )
    p.add_argument("--task", type=task_name, default=None, help=f"task (default {recipe.task})")
    p.add_argument(
        "--alpha", type=weight, default=None, help=f"dispersion weight (default {recipe.objective.alpha})"
    )
    p.add_argument(
        "--nfe",
        type=at_least(1),
        nargs="+",
        default=None,
        help=f"NFE to evaluate (default {recipe.evaluation.nfe})",
    )
    p.add_argument(
        "--train-steps",
        type=at_least(1),
        default=None,
        help=f"gradient steps (default {recipe.training.train_steps})",
    )
    p.add_argument(
        "--demos", type=at_least(1), default=None, help=f"demonstrations (default {recipe.data.demos})"
    )
    p.add_argument(
        "--chunk-len",
        type=at_least(1),
        default=None,
        help=f"action chunk length (default {recipe.data.chunk_len})",
    )
    p.add_argument(
        "--act-steps",
        type=at_least(1),
        default=None,
        help="actions executed per chunk (default: the whole chunk)",
    )
    p.add_argument(
        "--eval-episodes",
        type=at_least(1),
        default=None,
        help=f"episodes per NFE (default {recipe.evaluation.eval_episodes})",
    )
    p.add_argument(
        "--num-envs",
        type=at_least(1),
        default=None,
        help=f"parallel eval envs (default {recipe.evaluation.num_envs})",
    )
    p.add_argument(
        "--seed", type=at_least(0), default=None, help=f"training seed (default {recipe.training.seed})"
    )
    p.add_argument(
        "--eval-seed",
        type=at_least(0),
        default=None,
        help=f"evaluation seed (default {recipe.evaluation.eval_seed})",
    )
    p.add_argument(
        "--heartbeat-timeout",
        type=positive_seconds,
        default=None,
        metavar="SECONDS",
        help="with --num-envs > 1, end the evaluation when a worker is silent this long "
        f"(default {recipe.evaluation.heartbeat_timeout_s:g})",
    )
    p.add_argument(
        "--keep-every",
        type=at_least(1),
        default=None,
        help="keep a checkpoint every N steps in <out>/snapshots/",
    )
    p.add_argument("--quick", action="store_true", help=f"small CPU budget: {recipe.quick}")
    p.add_argument("--out", default=None, help="output folder (default runs/<name>_<task>)")
    p.add_argument("--data-dir", default="data", help="demonstration cache (default data/)")
    p.add_argument(
        "--precision",
        choices=("fp32", "bf16"),
        default=None,
        help=f"forward-pass precision (default {recipe.training.precision}; bf16: autocast, for GPUs)",
    )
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
        help="train on this robomimic HDF5 file (all its demos) instead of generating demonstrations",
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
    return p


def _apply_overrides(recipe: Recipe, args: argparse.Namespace) -> Recipe:
    from dm1.recipe.presets import on_task

    if args.task is not None:
        recipe = on_task(recipe, args.task)
    if args.quick:
        recipe = recipe.with_(**recipe.quick)
    overrides = {
        "alpha": args.alpha,
        "nfe": tuple(args.nfe) if args.nfe else None,
        "train_steps": args.train_steps,
        "demos": args.demos,
        "chunk_len": args.chunk_len,
        "act_steps": args.act_steps,
        "eval_episodes": args.eval_episodes,
        "num_envs": args.num_envs,
        "seed": args.seed,
        "eval_seed": args.eval_seed,
        "heartbeat_timeout_s": args.heartbeat_timeout,
        "keep_every": args.keep_every,
        "precision": args.precision,
    }
    return recipe.with_(**{k: v for k, v in overrides.items() if v is not None})


def configure(recipe: Recipe, argv: Sequence[str] | None = None) -> tuple[Recipe, argparse.Namespace]:
    """``recipe`` with the command-line overrides of ``argv`` applied, and the parsed arguments."""
    parser = _parser(recipe)
    args = parser.parse_args(argv)
    if args.alpha is not None and recipe.objective.dispersion is None:
        parser.error(f"--alpha: recipe {recipe.name!r} has no dispersion to weigh")
    if args.resume and args.init_from:
        parser.error("--resume continues a run, --init-from starts one from other weights: give one")
    if args.resume and args.overwrite:
        parser.error("--resume continues the run in --out, --overwrite replaces it: give one")
    if args.init_from and not Path(args.init_from).is_file():
        parser.error(f"--init-from: no checkpoint file {args.init_from}")
    if args.data is not None:
        if not Path(args.data).is_file():
            parser.error(f"--data: no file {args.data}")
        if args.demos is not None:
            parser.error("--data trains on every demo of the file: leave out --demos")
    try:
        recipe = _apply_overrides(recipe, args)
    except ValueError as err:
        parser.error(str(err))
    if args.data is not None:
        try:
            runner.check_demonstrations(Path(args.data), recipe.task)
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
        )
