"""Soak: a training killed with SIGKILL at random moments and resumed each time ends bit-identical to an
uninterrupted run of the same steps, and a long evaluation holds its memory (issue 42, item 2).

``train``: a recipe trains ``--train-steps`` twice from the same start, side by side at one thread each:
once straight through (``<root>/straight``), once killed (SIGKILL to its whole process group) after a
random ``[--kill-min, --kill-max]`` seconds of each life and restarted with ``--resume`` until it
finishes (``<root>/killed``). Both cut the evaluation to one episode of two steps. Then every tensor of
the two final checkpoints (weights, EMA, optimizer and RNG states) and every loss column of the two
training logs are compared for equality. Recipes checkpoint every 10% of the run and every 5 minutes,
so a kill costs at most 5 minutes.

``eval``: ``dm1-eval``'s pool of ``--num-envs`` workers runs ``--episodes`` episodes of a checkpoint,
and the resident memory of the calling process and of each child process (the env workers and
multiprocessing's helper) is read at the ``--first``-th counted episode and at the last; the growth is
``last / first - 1`` (target: <= 10%).

``all`` runs both. Figures go to stdout and ``<root>/soak.json``::

    python benchmarks/soak.py all --recipe mf_disp_square --train-steps 200000 --root runs/soak \\
        --checkpoint zoo/square_mf_disp.pt --episodes 500      # about 2 h of training, 40 min of eval

    python benchmarks/soak.py train --recipe mf_disp_lift --train-steps 300 --kill-min 8 --kill-max 20 \\
        --root /tmp/soak                                        # a few minutes, to try it
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from dm1.utils.digest import nested_tensors

ROOT = Path(__file__).resolve().parents[1]
#: a recipe's evaluation cut to one episode of two steps (what is compared is the training)
_NO_EVALUATION = ["--nfe", "1", "--eval-episodes", "1", "--max-episode-steps", "2", "--num-envs", "1"]
_NO_EVALUATION += ["--mcap-episodes", "0"]
#: log columns that measure the machine, not the run
_TIMING_COLUMNS = {"steps_per_s", "train_s"}


def _recipe_command(args, steps: int, out: Path, resume: bool) -> list[str]:
    command = [sys.executable, str(ROOT / "recipes" / f"{args.recipe}.py"), "--train-steps", str(steps)]
    command += ["--threads", "1", "--out", str(out), "--data-dir", str(args.data_dir), *_NO_EVALUATION]
    return command + shlex.split(args.recipe_args) + (["--resume"] if resume else [])


def _start(command: list[str], log: Path) -> subprocess.Popen:
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with log.open("ab") as sink:  # its own session: a kill reaches the workers it starts too
        return subprocess.Popen(command, stdout=sink, stderr=sink, env=env, start_new_session=True)


def _killed_run(args, out: Path, rng: random.Random) -> dict:
    """Run the recipe into ``out``, SIGKILLing it after each random life, until it exits; its history."""
    kills, lives = 0, []
    while True:
        resume = (out / "checkpoint.pt").exists()
        command = _recipe_command(args, args.train_steps, out, resume)
        process = _start(command, args.root / "killed.log")
        life = rng.uniform(args.kill_min, args.kill_max)
        try:
            code = process.wait(timeout=life)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
            kills += 1
            lives.append(round(life, 1))
            continue
        if code != 0:
            raise SystemExit(f"the killed run's restart exited {code}: see {args.root / 'killed.log'}")
        return {"kills": kills, "lives_s": lives}


def _loss_rows(path: Path) -> list[dict]:
    with path.open() as handle:
        return [{k: v for k, v in row.items() if k not in _TIMING_COLUMNS} for row in csv.DictReader(handle)]


def compare_runs(straight: Path, killed: Path) -> dict:
    """Every checkpoint tensor and loss-log value of two run folders, compared for equality."""
    a = torch.load(straight / "checkpoint.pt", weights_only=True)
    b = torch.load(killed / "checkpoint.pt", weights_only=True)
    ta, tb = dict(nested_tensors(a)), dict(nested_tensors(b))
    differ = sorted(
        k for k in ta.keys() | tb.keys() if k not in ta or k not in tb or not torch.equal(ta[k], tb[k])
    )
    logs_equal = _loss_rows(straight / "train_log.csv") == _loss_rows(killed / "train_log.csv")
    return {
        "steps": [a["step"], b["step"]],
        "tensors_compared": len(ta),
        "tensors_differing": differ,
        "loss_logs_equal": logs_equal,
        "bit_identical": not differ and logs_equal and a["step"] == b["step"],
    }


def train_soak(args) -> dict:
    args.root.mkdir(parents=True, exist_ok=True)
    straight, killed = args.root / "straight", args.root / "killed"
    # the demonstrations once, before either run (a kill while they are written would only cost time)
    warm = _recipe_command(args, 1, args.root / "warmup", resume=False)
    subprocess.run([*warm, "--overwrite"], check=True, stdout=subprocess.DEVNULL)
    tic = time.monotonic()
    reference = _start(
        _recipe_command(args, args.train_steps, straight, False),
        args.root / "straight.log",
    )
    history = _killed_run(args, killed, random.Random(args.seed))
    if reference.wait() != 0:
        raise SystemExit(f"the straight run failed: see {args.root / 'straight.log'}")
    run = {"recipe": args.recipe, "train_steps": args.train_steps, "wall_s": round(time.monotonic() - tic)}
    return run | history | compare_runs(straight, killed)


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def memory_soak(args) -> dict:
    from dm1.eval import EvalSetup, evaluate, load_policy

    loaded = load_policy(args.checkpoint)
    setup = EvalSetup.for_policy(loaded, episodes=args.episodes, num_envs=args.num_envs, seed=args.eval_seed)
    marks: dict[str, dict] = {}
    counted = 0

    def watch(env_index, successes, frames) -> None:
        nonlocal counted
        counted += len(successes)
        for name, at in (("first", args.first), ("last", args.episodes)):
            if name not in marks and counted >= at:
                children = {str(pid): round(_rss_mb(pid), 1) for pid in _children(os.getpid())}
                marks[name] = {
                    "episode": counted,
                    "parent_mb": round(_rss_mb(os.getpid()), 1),
                    "children_mb": children,
                }

    torch.set_num_threads(1)
    tic = time.monotonic()
    result = evaluate(loaded.policy, setup, progress=watch)
    first, last = marks["first"], marks["last"]
    shared = first["children_mb"].keys() & last["children_mb"].keys()
    growth = {"parent": last["parent_mb"] / first["parent_mb"] - 1}
    growth |= {
        f"child {pid}": last["children_mb"][pid] / first["children_mb"][pid] - 1 for pid in sorted(shared)
    }
    return {
        "checkpoint": str(args.checkpoint),
        "episodes": result.episodes,
        "success_rate": result.success_rate,
        "wall_s": round(time.monotonic() - tic),
        "first": first,
        "last": last,
        "growth": {k: round(v, 4) for k, v in growth.items()},
        "within_10_percent": all(v <= 0.10 for v in growth.values()),
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("what", choices=("train", "eval", "all"))
    parser.add_argument(
        "--root", type=Path, default=Path("runs/soak"), help="where the runs and soak.json go"
    )
    parser.add_argument("--recipe", default="mf_disp_square", help="a file of recipes/, without .py")
    parser.add_argument("--train-steps", type=int, default=200_000)
    parser.add_argument("--recipe-args", default="", help='more recipe flags, e.g. "--demos 100"')
    parser.add_argument("--kill-min", type=float, default=120.0, help="shortest life before a kill, seconds")
    parser.add_argument("--kill-max", type=float, default=420.0, help="longest life before a kill, seconds")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    parser.add_argument("--checkpoint", type=Path, default=Path("zoo/square_mf_disp.pt"))
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--first", type=int, default=50, help="the episode whose memory is the baseline")
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument("--eval-seed", type=int, default=7)
    args = parser.parse_args(argv)
    if not 0 < args.kill_min <= args.kill_max:
        parser.error("need 0 < --kill-min <= --kill-max")
    if not 0 < args.first < args.episodes:
        parser.error("need 0 < --first < --episodes")
    report = {}
    if args.what in ("train", "all"):
        report["train"] = train_soak(args)
    if args.what in ("eval", "all"):
        report["eval"] = memory_soak(args)
    args.root.mkdir(parents=True, exist_ok=True)
    tmp = args.root / ".soak.json.tmp"
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, args.root / "soak.json")
    print(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
