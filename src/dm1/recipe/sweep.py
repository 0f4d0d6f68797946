"""``python -m dm1.recipe.sweep``: run several presets (in turn) and write one results table, ``<out>/summary.md``
and ``.json``.

Examples (``dm1-sweep`` is the same command)::

    python -m dm1.recipe.sweep --tasks lift can square --recipes rf sc mf mf_disp
    python -m dm1.recipe.sweep --tasks square --recipes sc_l2 sc_cos sc_hinge sc_cov --quick
    python -m dm1.recipe.sweep --tasks square --recipes mf_disp --alphas 0.1 0.5 0.9

A recipe name is a preset of :mod:`dm1.recipe.presets` (the configuration ``recipes/<name>_<task>.py`` runs), moved
to each task asked for. Each run goes to
``<out>/<name>_<task>[_alpha<a>]`` (the suffix only for an alpha other than the recipe's) with everything the
recipe writes. Finished runs (an ``eval_nfe<K>.json`` for every K) are skipped and ``--resume`` continues
an interrupted one from its checkpoint, so a sweep can be stopped and restarted. ``--collect`` runs
nothing: it tabulates the finished runs (the NFE evaluated so far) and lists the unfinished ones.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from dm1.cli.errors import one_line_errors
from dm1.cli.types import add_memory_budget_flag, weight
from dm1.eval import read_result
from dm1.recipe import eval_paths, run_or_collect
from dm1.recipe.cli import add_recipe_flags, given_recipe_fields
from dm1.recipe.config import Recipe
from dm1.recipe.presets import PRESETS, preset
from dm1.tasks import TASKS
from dm1.utils.atomic import atomic_path, check_writable
from dm1.utils.output_lock import lock_output


def _row(result: dict) -> str:
    lo, hi = result["success_ci95"]
    alpha = "-" if result["alpha"] is None else f"{result['alpha']:g}"
    return (
        f"| {result['task']} | {result['method']} | {alpha} | {result['nfe']} "
        f"| {result['success_rate']:.3f} | [{lo:.3f}, {hi:.3f}] | {result['episodes']} "
        f"| {result['mean_return']:.2f} | {result['latency_ms']:.2f} |"
    )


def _write_summary(out: Path, results: list[dict]) -> str:
    header = (
        "| task | method | alpha | NFE | success | 95% CI | episodes | mean return | latency ms |\n"
        "|---|---|---|---|---|---|---|---|---|"
    )
    table = "\n".join([header, *(_row(r) for r in results)])
    for name, text in (("summary.md", table + "\n"), ("summary.json", json.dumps(results, indent=1))):
        with atomic_path(out / name) as tmp:
            tmp.write_text(text)
    return table


HELP = """Run several presets in turn, each moved to every --tasks task, and write one results table
(<out>/summary.md and .json). Finished runs are skipped and --resume continues an interrupted one, so a
sweep can be stopped and restarted; --collect runs nothing and tabulates what is finished.

examples:
  dm1-sweep --tasks lift can square --recipes rf sc mf mf_disp
  dm1-sweep --tasks square --recipes sc_l2 sc_cos sc_hinge sc_cov --quick
  dm1-sweep --tasks square --recipes mf_disp --alphas 0.1 0.5 0.9"""


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="dm1-sweep",
        description=HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--tasks", nargs="+", default=["lift", "can", "square"], choices=sorted(TASKS))
    p.add_argument("--recipes", nargs="+", default=["rf", "sc", "mf", "mf_disp"], choices=sorted(PRESETS))
    p.add_argument(
        "--alphas", nargs="+", type=weight, default=None, help="dispersion weights (dispersive recipes)"
    )
    p.add_argument(
        "--quick", action="store_true", help="apply each recipe's --quick budget, but keep its NFE list"
    )
    p.add_argument("--resume", action="store_true", help="continue unfinished runs from their checkpoints")
    p.add_argument("--collect", action="store_true", help="run nothing; tabulate what is finished")
    p.add_argument("--out", default="runs/sweep")
    p.add_argument("--data-dir", default="data")
    add_memory_budget_flag(p)
    add_recipe_flags(p, Recipe("sweep"), exclude=("alpha",), default_text="each recipe's")  # alpha: --alphas
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    with (
        one_line_errors("dm1-sweep"),
        lock_output(args.out, "sweep's runs and summary", enabled=not args.collect),
    ):
        _sweep(args)


def _sweep(args: argparse.Namespace) -> None:
    out = check_writable(args.out, "sweep's runs and summary") if not args.collect else Path(args.out)
    overrides = given_recipe_fields(args, Recipe("sweep"))
    results = []
    for task in args.tasks:
        for name in args.recipes:
            base = preset(name, task)
            if args.quick:
                base = base.with_(**{k: v for k, v in base.quick.items() if k != "nfe"})
            base = base.with_(**overrides)
            alphas = args.alphas if args.alphas and base.objective.dispersion else [base.objective.alpha]
            for alpha in alphas:
                recipe = base.with_(alpha=alpha)
                run_dir = out / (
                    f"{name}_{task}" + ("" if alpha == base.objective.alpha else f"_alpha{alpha:g}")
                )
                if args.collect:
                    done = eval_paths(recipe, run_dir)
                    found = [read_result(f) for f in done if f.exists()]
                    if len(found) < len(done):
                        print(f"unfinished: {run_dir} ({len(found)}/{len(done)} NFE evaluated)")
                else:
                    resume = args.resume and (run_dir / "checkpoint.pt").exists()  # else: not started yet
                    found = run_or_collect(recipe, run_dir, Path(args.data_dir), resume=resume)
                results += [r | {"alpha": alpha if recipe.objective.dispersion else None} for r in found]
    print(_write_summary(out, results))


if __name__ == "__main__":
    main()
