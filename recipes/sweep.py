"""Run several recipes (in turn) and write one results table: ``runs/sweep/summary.md`` and ``.json``.

Examples:
    python recipes/sweep.py --tasks lift can square --recipes rf sc mf mf_disp
    python recipes/sweep.py --tasks square --recipes sc_l2 sc_cos sc_hinge sc_cov --quick
    python recipes/sweep.py --tasks square --recipes mf_disp --alphas 0.1 0.5 0.9

Each run goes to ``<out>/<recipe>_<task>[_alpha<a>]`` with everything the recipe writes; finished runs
(an ``eval_nfe<K>.json`` for every K) are skipped, so the sweep can be restarted.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace
from pathlib import Path

from dm1.recipe import QUICK_LOW_DIM, Recipe, run

BASE = {
    "rf": Recipe(name="rf", method="rf", nfe=(1, 2, 5, 128)),
    "sc": Recipe(name="sc", method="sc", nfe=(1, 2, 5, 32)),
    "mf": Recipe(name="mf", method="mf", nfe=(1, 2, 5)),
    "mf_disp": Recipe(name="mf_disp", method="mf", dispersion="infonce_l2", nfe=(1, 2, 5)),
    "sc_l2": Recipe(name="sc_l2", method="sc", dispersion="infonce_l2", nfe=(1, 2, 5, 32)),
    "sc_cos": Recipe(name="sc_cos", method="sc", dispersion="infonce_cos", nfe=(1, 2, 5, 32)),
    "sc_hinge": Recipe(
        name="sc_hinge", method="sc", dispersion="hinge", dispersion_kwargs={"margin": 2.0}, nfe=(1, 2, 5, 32)
    ),
    "sc_cov": Recipe(name="sc_cov", method="sc", dispersion="covariance", alpha=0.1, nfe=(1, 2, 5, 32)),
}


def _row(result: dict) -> str:
    lo, hi = result["success_ci95"]
    return (
        f"| {result['task']} | {result['method']} | {result['steps']} | {result['success_rate']:.3f} "
        f"| [{lo:.3f}, {hi:.3f}] | {result['episodes']} | {result['mean_return']:.2f} | {result['latency_ms']:.2f} |"
    )


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["lift", "can", "square"])
    p.add_argument("--recipes", nargs="+", default=["rf", "sc", "mf", "mf_disp"], choices=sorted(BASE))
    p.add_argument(
        "--alphas", nargs="+", type=float, default=None, help="dispersion weights (dispersive recipes)"
    )
    p.add_argument("--train-steps", type=int, default=None)
    p.add_argument("--demos", type=int, default=None)
    p.add_argument("--eval-episodes", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--quick", action="store_true", help=f"apply {QUICK_LOW_DIM} (each recipe keeps its NFE list)"
    )
    p.add_argument("--out", default="runs/sweep")
    p.add_argument("--data-dir", default="data")
    args = p.parse_args(argv)
    out = Path(args.out)
    results = []
    for task in args.tasks:
        for name in args.recipes:
            alphas = args.alphas if args.alphas and BASE[name].dispersion else [BASE[name].alpha]
            for alpha in alphas:
                recipe = replace(BASE[name], task=task, alpha=alpha, seed=args.seed)
                if args.quick:
                    recipe = replace(recipe, **{k: v for k, v in QUICK_LOW_DIM.items() if k != "nfe"})
                overrides = {
                    "train_steps": args.train_steps,
                    "demos": args.demos,
                    "eval_episodes": args.eval_episodes,
                }
                recipe = replace(recipe, **{k: v for k, v in overrides.items() if v is not None})
                tag = f"{name}_{task}" + (f"_alpha{alpha:g}" if args.alphas and recipe.dispersion else "")
                run_dir = out / tag
                done = [run_dir / f"eval_nfe{k}.json" for k in recipe.nfe]
                if all(f.exists() for f in done):
                    results += [json.loads(f.read_text()) | {"alpha": alpha} for f in done]
                    continue
                results += [r | {"alpha": alpha} for r in run(recipe, run_dir, Path(args.data_dir))]
    out.mkdir(parents=True, exist_ok=True)
    header = "| task | method | NFE | success | 95% CI | episodes | mean return | latency ms |\n|---|---|---|---|---|---|---|---|"
    table = "\n".join([header, *(_row(r) for r in results)])
    for name, text in (("summary.md", table + "\n"), ("summary.json", json.dumps(results, indent=1))):
        tmp = out / f".{name}.tmp"
        tmp.write_text(text)
        os.replace(tmp, out / name)
    print(table)


if __name__ == "__main__":
    main()
