"""Which learner choices make MeanFlow learn: the Can ablation of ``docs/results.md`` (issue 8).

Every row trains one recipe (default ``mf``: MeanFlow on low-dim Can, 100 scripted demos, 10 000 steps,
batch 256) and evaluates it at 1 and 5 NFE over 50 episodes. The rows start from dm1's former defaults
(:data:`FORMER_DEFAULTS`) and switch the :data:`FACTORS`, the ways an independent page-of-torch learner
(``plain``, which reaches 0.98 on this data) differs from them, each alone (``single``) and then one
after another (``cumulative``, whose last row, ``plain``, has them all); ``variants`` change one thing
of ``plain`` (:data:`VARIANTS`), among them ``study_default``, today's defaults of :class:`~dm1.recipe.Recipe`.

Examples::

    python studies/learner_ablation.py --rows single --shard 0/2 &   # two processes share the rows
    python studies/learner_ablation.py --rows single --shard 1/2
    python studies/learner_ablation.py --rows cumulative --recipe rf --nfe 1 128
    python studies/learner_ablation.py --rows single cumulative --collect   # tabulate, run nothing

Each row goes to ``<out>/<recipe>_<row>`` (finished rows are skipped, ``--resume`` continues an
interrupted one); the table is printed and written to ``<out>/<recipe>_ablation.md``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import torch

from dm1.cli.types import shard_spec
from dm1.eval import read_result
from dm1.losses import objective_options
from dm1.recipe import Recipe, eval_paths, run_or_collect
from dm1.recipe.presets import preset
from dm1.utils.atomic import atomic_path

#: the learner of dm1 before issue 8 (what ``Recipe`` defaulted to)
FORMER_DEFAULTS = {
    "options": {"adaptive_p": 1.0},
    "interval": "start",
    "time_dim": 16,
    "time_hidden": 32,
    "activation": "mish",
    "layer_norm": False,
    "cond_hidden": 128,
    "ema_decay": 0.995,
    "warmup_steps": 200,
    "min_lr_ratio": 0.1,
    "weight_decay": 1e-6,
    "grad_clip": 1.0,
    "split": "train",
    "lr": 3e-4,
    "embed_activation": "mish",
    "dispersion_rows": None,
}

#: (row name, what it switches) in cumulative order; together they give the plain learner
FACTORS: list[tuple[str, dict]] = [
    ("plain_mse", {"options": {"adaptive_p": 0.0}}),
    ("time_t_gap_64", {"interval": "length", "time_dim": 64, "time_hidden": None}),
    ("preln_silu_trunk", {"activation": "silu", "layer_norm": True}),
    ("flat_obs", {"cond_hidden": None}),
    ("ema_0999", {"ema_decay": 0.999}),
    ("constant_lr", {"warmup_steps": 0, "min_lr_ratio": 1.0}),
    ("weight_decay_001", {"weight_decay": 0.01}),
    ("no_grad_clip", {"grad_clip": None}),
    ("all_demos", {"split": None}),
]

#: (row name, change from the plain learner); ``default`` is issue 8's ``Recipe`` defaults: the plain
#: learner with DM1's embedding MLPs kept, so that dispersion has parameters to act on; ``study_default``
#: is today's, with the Square study's cheaper step and schedule (``docs/results.md``)
VARIANTS: list[tuple[str, dict]] = [
    ("default", {"time_hidden": 128, "cond_hidden": 128}),
    ("default_t_r", {"time_hidden": 128, "cond_hidden": 128, "interval": "start"}),
    (
        "study_default",
        {
            "time_hidden": 128,
            "cond_hidden": 128,
            "embed_activation": "silu",
            "dispersion_rows": 64,
            "lr": 1e-3,
            "warmup_steps": 500,
            "min_lr_ratio": 0.0,
        },
    ),
]

ROW_KINDS = ("single", "cumulative", "variants")


def plain() -> dict:
    """The plain learner, for the fields :data:`FORMER_DEFAULTS` names: every factor switched."""
    return FORMER_DEFAULTS | {k: v for _, change in FACTORS for k, v in change.items()}


def rows(kinds: list[str]) -> list[tuple[str, dict]]:
    """``(row name, Recipe overrides)``: the former defaults, then each factor alone and/or cumulatively,
    and/or the :data:`VARIANTS` of the plain learner."""
    out = [("former", dict(FORMER_DEFAULTS))]
    if "single" in kinds:
        out += [(name, FORMER_DEFAULTS | change) for name, change in FACTORS]
    if "cumulative" in kinds:
        config = dict(FORMER_DEFAULTS)
        for i, (name, change) in enumerate(FACTORS):
            config |= change
            if "single" in kinds and i in (0, len(FACTORS) - 1):
                continue  # the first is the first single row, the last is "plain" below
            out.append((f"upto_{i + 1}_{name}", dict(config)))
        if "single" in kinds:  # the last cumulative row has every factor
            out.append(("plain", plain()))
    if "variants" in kinds:
        out += [(name, plain() | change) for name, change in VARIANTS]
    return out


def with_row(base: Recipe, overrides: dict) -> Recipe:
    """``base`` with a row's overrides; objective options the base's objective does not take (MeanFlow's
    ``adaptive_p`` on a ReFlow recipe) are left out, so every row runs for every ``--recipe``."""
    accepted = objective_options(base.objective.objective)
    kept = {k: v for k, v in overrides.get("options", {}).items() if k in accepted}
    return base.with_(**(overrides | {"options": base.objective.options | kept}))


def result_cell(result: dict | None) -> str:
    """``wins/episodes [lo, hi]`` of an evaluation result, ``-`` for none."""
    if result is None:
        return "-"
    lo, hi = result["success_ci95"]
    wins = round(result["success_rate"] * result["episodes"])
    return f"{wins}/{result['episodes']} [{lo:.2f}, {hi:.2f}]"


def final_mse(run_dir: Path, rows: int = 10) -> float | None:
    """The unweighted training error (``mse``), averaged over the last ``rows`` rows of
    ``train_log.csv`` (the last 10% of a recipe's run)."""
    path = run_dir / "train_log.csv"
    if not path.exists():
        return None
    with path.open() as handle:
        values = [float(row["mse"]) for row in csv.DictReader(handle) if row.get("mse")]
    return sum(values[-rows:]) / len(values[-rows:]) if values else None


def _table(recipe: Recipe, found: dict[str, tuple[list[dict], float | None]]) -> str:
    head = (
        "| row | switched | "
        + " | ".join(f"NFE {k}" for k in recipe.evaluation.nfe)
        + " | final training mse |"
    )
    lines = [head, "|" + "---|" * (3 + len(recipe.evaluation.nfe))]
    changes = dict(FACTORS) | dict(VARIANTS)
    for name, (results, mse) in found.items():
        by_nfe = {r["nfe"]: r for r in results}
        switched = ", ".join(f"{k}={v}" for k, v in changes.get(name, {}).items()) or "-"
        cells = " | ".join(result_cell(by_nfe.get(k)) for k in recipe.evaluation.nfe)
        lines.append(f"| {name} | {switched} | {cells} | {'-' if mse is None else f'{mse:.4f}'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rows", nargs="+", choices=ROW_KINDS, default=list(ROW_KINDS))
    p.add_argument("--recipe", default="mf", help="preset (dm1.recipe.presets); default mf")
    p.add_argument("--task", default="can")
    p.add_argument("--nfe", type=int, nargs="+", default=[1, 5])
    p.add_argument("--train-steps", type=int, default=10_000)
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--only", nargs="+", default=None, help="run only these row names")
    p.add_argument(
        "--shard",
        type=shard_spec,
        default=(0, 1),
        help="K/N: run every N-th row starting at K (parallel processes)",
    )
    p.add_argument("--collect", action="store_true", help="run nothing; tabulate the finished rows")
    p.add_argument("--resume", action="store_true", help="continue unfinished rows from their checkpoints")
    p.add_argument("--out", default="runs/ablation_can")
    p.add_argument("--data-dir", default="data")
    args = p.parse_args(argv)
    shard, shards = args.shard
    torch.set_num_threads(1)
    base = preset(args.recipe, args.task).with_(
        train_steps=args.train_steps,
        demos=args.demos,
        nfe=tuple(args.nfe),
        eval_episodes=args.eval_episodes,
        num_envs=1,
        seed=args.seed,
    )
    out = Path(args.out)
    found: dict[str, tuple[list[dict], float | None]] = {}
    for i, (name, overrides) in enumerate(rows(args.rows)):
        recipe = with_row(base, overrides)
        run_dir = out / f"{args.recipe}_{name}"
        mine = i % shards == shard and (args.only is None or name in args.only)
        if mine and not args.collect:
            results = run_or_collect(recipe, run_dir, Path(args.data_dir), resume=args.resume)
        else:
            results = [read_result(f) for f in eval_paths(recipe, run_dir) if f.exists()]
        found[name] = (results, final_mse(run_dir))
    table = _table(base, found)
    print(table)
    with atomic_path(out / f"{args.recipe}_ablation.md") as tmp:
        Path(tmp).write_text(table + "\n")


if __name__ == "__main__":
    main()
