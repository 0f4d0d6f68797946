"""Success rate against training steps: evaluate every kept checkpoint of a run.

Train with kept checkpoints first (``--keep-every``), then evaluate each one::

    python recipes/mf_disp_square.py --keep-every 5000 --train-steps 30000 --out runs/mf_disp_square_curve
    python studies/success_curve.py --run runs/mf_disp_square_curve --nfe 1 --episodes 20

Each snapshot ``<run>/snapshots/step_<k>.pt`` is evaluated on the task it was trained on (read from the
checkpoint) with the evaluation seed given, into ``<run>/curve/step_<k>_nfe<K>.json``; finished points
are skipped. The table (steps, success, 95% interval, wall time of training to that point) is printed
and written to ``<run>/curve/curve.md``. The wall time is the snapshot's own ``train_seconds`` (exact,
over every resumed segment); snapshots written before that field (2026-12-18) fall back to
``train_log.csv``'s row of the same step, or ``-`` where that step was not logged.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from dm1.eval import EvalSetup, evaluate, load_policy, read_result
from dm1.train.checkpoint import load_checkpoint
from dm1.train.logs import training_seconds
from dm1.train.trainer import SNAPSHOT_DIR
from dm1.utils.atomic import atomic_path


def snapshot_seconds(snapshot: Path, logged: float | None) -> float | None:
    """Training wall time up to a kept checkpoint: its ``train_seconds``, else ``logged`` (the log's)."""
    seconds = load_checkpoint(snapshot).get("train_seconds")
    return logged if seconds is None else float(seconds)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a recipe's --out folder with snapshots/")
    p.add_argument("--nfe", type=int, nargs="+", default=[1])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--num-envs", type=int, default=1)
    p.add_argument("--seed", type=int, default=100, help="evaluation seed (default 100, the recipes')")
    p.add_argument("--max-episode-steps", type=int, default=None, help="episode limit (default: the task's)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    run = Path(args.run)
    snapshots = sorted((run / SNAPSHOT_DIR).glob("step_*.pt"))
    if not snapshots:
        raise SystemExit(f"{run / SNAPSHOT_DIR}: no kept checkpoints (train with --keep-every N)")
    logged = training_seconds(run)
    lines = ["| training steps | NFE | success | 95% CI | training s |", "|---|---|---|---|---|"]
    for snapshot in snapshots:
        step = int(snapshot.stem.split("_")[1])
        seconds = snapshot_seconds(snapshot, logged.get(step))
        wall = "-" if seconds is None else f"{seconds:.0f}"
        for nfe in args.nfe:
            out = run / "curve" / f"{snapshot.stem}_nfe{nfe}.json"
            if out.exists():
                result = read_result(out)
            else:
                loaded = load_policy(snapshot)
                setup = EvalSetup.for_policy(
                    loaded,
                    episodes=args.episodes,
                    num_envs=args.num_envs,
                    nfe=nfe,
                    seed=args.seed,
                    max_episode_steps=args.max_episode_steps,
                )
                result = evaluate(loaded.policy, setup, out=out, progress=True).to_dict()
            lo, hi = result["success_ci95"]
            lines.append(f"| {step} | {nfe} | {result['success_rate']:.2f} | [{lo:.2f}, {hi:.2f}] | {wall} |")
            print(lines[-1], flush=True)
    with atomic_path(run / "curve" / "curve.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
