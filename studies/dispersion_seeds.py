"""Does dispersion help MeanFlow at one step? MF vs MF + InfoNCE-L2 vs MF + InfoNCE-cosine, 3 training seeds.

Every run is its preset on the task at the recipes' defaults (Square: 34 000 steps on the DART
demonstrations), evaluated at 1 NFE over 50 episodes on evaluation seed 7 (no screen used it) in 1 env
(``--obs image``: the image presets ``mf_image``, ``mf_disp_image``, ``mf_cos_image``, in 2 envs, the
image recipes' evaluation), executing the preset's ``act_steps``; each run goes to
``<out>/<preset>_s<seed>``. The table pools the
successes of the seeds (Wilson 95%) and gives the effective rank of each hooked embedding and, for an
image policy, of each camera's encoder readout (``cond_embed.readout.<camera>``, measured, not hooked;
:func:`dm1.metrics.embedding_stats`, the held-out ``valid`` demos) beside it, averaged over the seeds.

Examples::

    python studies/dispersion_seeds.py --shard 0/2 &    # two processes (1 thread each) share the runs
    python studies/dispersion_seeds.py --shard 1/2
    python studies/dispersion_seeds.py --collect        # tabulate the finished runs, run nothing
    python studies/dispersion_seeds.py --seeds 1 2 --shard 0/2   # only seeds 1 and 2
    python studies/dispersion_seeds.py --task can --obs image --threads 2 --out runs/dispersion_image

Finished runs are skipped and an interrupted one resumes from its checkpoint, so the command can be
stopped and restarted; the table goes to ``<out>/dispersion_seeds.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from dm1.cli.types import shard_spec
from dm1.eval import read_result, wilson_interval
from dm1.metrics import embedding_stats
from dm1.nn import EMBEDDING_LAYERS
from dm1.recipe import Recipe, demonstrations, eval_paths, run_or_collect
from dm1.recipe.presets import preset
from dm1.train import load_policy
from dm1.utils.atomic import atomic_path

#: observation mode -> (MF, MF + InfoNCE-L2, MF + InfoNCE-cosine) presets, and the envs they are evaluated in
PRESETS = {"low_dim": ("mf", "mf_disp", "mf_cos"), "image": ("mf_image", "mf_disp_image", "mf_cos_image")}
EVAL_ENVS = {"low_dim": 1, "image": 2}
SEEDS = (0, 1, 2)
EVAL_SEED = 7


def run_recipe(name: str, task: str, seed: int, episodes: int) -> Recipe:
    """Preset ``name`` on ``task`` at training seed ``seed``, evaluated as the module doc says."""
    recipe = preset(name, task)
    return recipe.with_(
        seed=seed, nfe=(1,), eval_seed=EVAL_SEED, num_envs=EVAL_ENVS[recipe.data.obs], eval_episodes=episodes
    )


def _ranks(recipe: Recipe, run_dir: Path, data_dir: Path) -> dict[str, float] | None:
    """Effective rank per layer of :func:`~dm1.metrics.embedding_stats` (the hooked ones, then the camera
    readouts of an image policy) of the run's checkpoint on its held-out demos (``None`` without one)."""
    if not (run_dir / "checkpoint.pt").exists():
        return None
    data = demonstrations(recipe, data_dir)  # the run trained on it, so it exists
    stats, _, _ = embedding_stats(load_policy(run_dir / "checkpoint.pt"), data)
    return {layer: layer_stats["effective_rank"] for layer, layer_stats in stats.items()}


def _row(name: str, runs: dict[int, tuple[dict | None, dict | None]]) -> dict:
    results = {seed: result for seed, (result, _) in runs.items() if result is not None}
    wins = {seed: round(r["success_rate"] * r["episodes"]) for seed, r in results.items()}
    counts = {seed: r["episodes"] for seed, r in results.items()}
    episodes = sum(counts.values())
    ranks = [rank for _, rank in runs.values() if rank is not None]
    return {
        "preset": name,
        "successes": wins,
        "episodes": counts,
        "pooled": (sum(wins.values()), episodes),
        "pooled_ci95": wilson_interval(sum(wins.values()), episodes) if episodes else None,
        "effective_rank": {layer: sum(r[layer] for r in ranks) / len(ranks) for layer in ranks[0]}
        if ranks
        else None,
    }


def _table(rows: list[dict]) -> str:
    ranked = [layer for row in rows for layer in row["effective_rank"] or {}]
    layers = list(dict.fromkeys([*EMBEDDING_LAYERS, *ranked]))  # the hooked layers, then the readouts
    head = "| method | " + " | ".join(f"seed {s}" for s in SEEDS) + " | pooled [95% CI] | "
    head += " | ".join(f"eff. rank {layer}" for layer in layers) + " |"
    lines = [head, "|" + "---|" * (2 + len(SEEDS) + len(layers))]
    for row in rows:
        cells = [
            f"{row['successes'][s]}/{row['episodes'][s]}" if s in row["successes"] else "-" for s in SEEDS
        ]
        wins, episodes = row["pooled"]
        pooled = "-"
        if episodes:
            lo, hi = row["pooled_ci95"]
            pooled = f"**{wins / episodes:.2f}** ({wins}/{episodes}) [{lo:.2f}, {hi:.2f}]"
        ranks = row["effective_rank"] or {}
        rank_cells = [f"{ranks[layer]:.1f}" if layer in ranks else "-" for layer in layers]
        lines.append(f"| {row['preset']} | " + " | ".join([*cells, pooled, *rank_cells]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="square")
    p.add_argument("--obs", choices=list(PRESETS), default="low_dim", help="which presets: low-dim or image")
    p.add_argument("--threads", type=int, default=1, help="torch threads of each run")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument(
        "--shard",
        type=shard_spec,
        default=(0, 1),
        help="K/N: run every N-th run starting at K (parallel processes)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        choices=SEEDS,
        default=list(SEEDS),
        help="training seeds to run (the table lists every finished one)",
    )
    p.add_argument("--collect", action="store_true", help="run nothing; tabulate the finished runs")
    p.add_argument("--out", default="runs/dispersion_seeds")
    p.add_argument("--data-dir", default="data")
    args = p.parse_args(argv)
    shard, shards = args.shard
    torch.set_num_threads(args.threads)
    out, data_dir = Path(args.out), Path(args.data_dir)
    presets = PRESETS[args.obs]
    runs: dict[str, dict[int, tuple[dict | None, dict | None]]] = {name: {} for name in presets}
    chosen = [(seed, name) for seed in args.seeds for name in presets]  # one seed of every method first
    mine = set() if args.collect else set(chosen[shard::shards])
    for seed in SEEDS:
        for name in presets:
            recipe = run_recipe(name, args.task, seed, args.episodes)
            run_dir = out / f"{name}_s{seed}"
            if (seed, name) in mine:
                resume = (run_dir / "checkpoint.pt").exists()
                run_or_collect(recipe, run_dir, data_dir, resume=resume)
            done = [read_result(path) for path in eval_paths(recipe, run_dir) if path.exists()]
            runs[name][seed] = (
                done[0] if done else None,
                _ranks(recipe, run_dir, data_dir) if done else None,
            )
    rows = [_row(name, runs[name]) for name in presets]
    table = _table(rows)
    print(table)
    with atomic_path(out / "dispersion_seeds.md") as tmp:
        tmp.write_text(table + "\n")
    with atomic_path(out / "dispersion_seeds.json") as tmp:
        tmp.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
