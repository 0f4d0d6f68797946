"""Which settings buy the most 1-NFE success per minute of training (issue 20): the Square study.

Every row is a set of :class:`~dm1.recipe.Recipe` field changes on top of a preset (default ``mf_disp``
on ``square``) and gets the same **training wall time** (``--budget-min``), not the same number of
steps: the row's own step rate is measured over a short probe run (``--probe-steps``, on the same
threads), and its ``train_steps`` is that rate times the budget. A row whose step is cheaper therefore
trains for more steps, which is the point of ranking by minutes. Its learning-rate schedule
(``min_lr_ratio`` below 1: cosine) ends at that step count. ``--calibrate`` probes every row of the
wave, one after another, and stores the plans (``<row>/plan.json``): run it alone on the machine
first, so that no probe is slowed by another job (a row without a plan probes when it starts).

Each row is evaluated at 1 and 5 NFE (``--nfe``) over ``--eval-episodes`` episodes; the table ranks
rows by 1-NFE successes and gives the 1-NFE / 5-NFE ratio, the steps trained, the measured training
minutes (``train_log.csv``) and the final training error.

Examples::

    python studies/efficiency_study.py --wave 1 --shard 0/2 &   # two processes share the rows
    python studies/efficiency_study.py --wave 1 --shard 1/2
    python studies/efficiency_study.py --wave 1 --collect       # tabulate, run nothing

Rows go to ``<out>/<row>`` (a finished row is skipped; ``--resume`` continues an interrupted one) and
the table to ``<out>/study.md``. ``--threads`` sets torch's intra-op threads for training (two
processes at a time on two cores: 1 each).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import torch
from learner_ablation import final_mse, result_cell

from dm1.eval import read_result
from dm1.recipe import Recipe, eval_paths, runner
from dm1.recipe.presets import preset
from dm1.train.logs import training_seconds
from dm1.utils.atomic import atomic_path

_FAST_COS = {
    "embed_activation": "silu",
    "dispersion_rows": 64,
    "warmup_steps": 500,
    "min_lr_ratio": 0.0,
    "lr": 1e-3,
}

#: wave -> (row name, Recipe field changes from the preset); every wave starts with its own base
WAVES: dict[int, list[tuple[str, dict]]] = {
    1: [
        ("base", {}),
        ("chunk16_act8", {"chunk_len": 16, "act_steps": 8}),
        ("chunk8_act4", {"chunk_len": 8, "act_steps": 4}),
        ("obs_h2", {"obs_horizon": 2}),
        ("cosine", {"warmup_steps": 500, "min_lr_ratio": 0.0}),
        ("cosine_lr1e3", {"warmup_steps": 500, "min_lr_ratio": 0.0, "lr": 1e-3}),
        ("batch128", {"batch_size": 128}),
        ("width512", {"width": 512}),
    ],
    # cumulative from wave 1's leads; "fast": the two cheaper-step changes (SiLU time/observation MLPs,
    # dispersion on 64 of the 256 rows); "cos": warm-up 500 and cosine decay to 0 from lr 1e-3
    2: [
        ("fast_cos", _FAST_COS),
        ("fast_cos_h2", _FAST_COS | {"obs_horizon": 2}),
        ("fast_cos_h2_c8a4", _FAST_COS | {"obs_horizon": 2, "chunk_len": 8, "act_steps": 4}),
        ("fast_cos_h2_c16a8", _FAST_COS | {"obs_horizon": 2, "chunk_len": 16, "act_steps": 8}),
        (
            "fast_cos_h2_c8a4_w512",
            _FAST_COS | {"obs_horizon": 2, "chunk_len": 8, "act_steps": 4, "width": 512},
        ),
        (
            "fast_cos_h2_c8a4_fr025",
            _FAST_COS | {"obs_horizon": 2, "chunk_len": 8, "act_steps": 4, "options": {"flow_ratio": 0.25}},
        ),
    ],
    # the data, on wave 2's best: 500 demonstrations instead of 200; DART-style noise (std 0.1) on the
    # expert's executed actions; Gaussian noise (std 0.01) on the normalised training observations
    3: [
        ("fast_cos_demos500", _FAST_COS | {"demos": 500}),
        ("fast_cos_dart01", _FAST_COS | {"demo_action_noise": 0.1}),
        ("fast_cos_obsnoise001", _FAST_COS | {"obs_noise": 0.01}),
    ],
    # MeanFlow's share of r != t rows on today's defaults (wave 3's winner: DART 0.1 data, 34 000 steps):
    # flow_ratio is the share with r = t, so fr025 has 75% of the rows with r != t, fr075 25% (default 50%)
    4: [
        ("fr025", {"options": {"flow_ratio": 0.25}}),
        ("fr075", {"options": {"flow_ratio": 0.75}}),
    ],
}


def measured_rate(recipe: Recipe, dataset, steps: int) -> float:
    """Training steps per second of ``recipe`` on ``dataset``, over ``steps`` steps after 20 of warm-up
    (nothing written; the weights are thrown away)."""
    from dm1.train import Trainer

    spec = runner.policy_spec(recipe, dataset.meta)
    buffer = dataset.replay_buffer(recipe.training.batch_size)
    config = recipe.with_(train_steps=steps + 20).training
    trainer = Trainer(runner.objective(recipe, runner.build_velocity_net(spec)), buffer.sample, config)
    trainer.config = replace(config, train_steps=20)  # the schedule stays the (steps + 20)-step one
    trainer.run()
    trainer.config = config
    tic = time.perf_counter()
    trainer.run()
    return steps / (time.perf_counter() - tic)


def training_minutes(run_dir: Path) -> float | None:
    """Training wall time of a finished row (``train_log.csv``), in minutes."""
    seconds = training_seconds(run_dir)
    return max(seconds.values()) / 60 if seconds else None


def planned_steps(recipe: Recipe, run_dir: Path, data: Path, budget_s: float, probe_steps: int) -> int:
    """The row's step count: stored in ``<run_dir>/plan.json`` (a resumed row keeps its plan), else its
    probed step rate times ``budget_s``, stored."""
    plan = run_dir / "plan.json"
    if plan.exists():
        return json.loads(plan.read_text())["train_steps"]
    rate = measured_rate(recipe, runner.load_dataset(recipe, data), probe_steps)
    steps = max(1, round(rate * budget_s))
    run_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(plan) as tmp:
        Path(tmp).write_text(json.dumps({"probe_steps_per_s": rate, "train_steps": steps}) + "\n")
    return steps


def run_row(recipe: Recipe, run_dir: Path, data: Path, budget_s: float, probe_steps: int, resume: bool):
    """Train ``recipe`` for ``budget_s`` seconds' worth of its own measured steps, then evaluate it."""
    recipe = recipe.with_(train_steps=planned_steps(recipe, run_dir, data, budget_s, probe_steps))
    if all(p.exists() for p in eval_paths(recipe, run_dir)):
        return
    resume = resume and (run_dir / "checkpoint.pt").exists()
    runner.run(recipe, run_dir, data.parent, resume=resume, data=data)


def table(rows: list[tuple[str, dict]], out: Path, nfe: tuple[int, ...]) -> str:
    """The rows ranked by 1-NFE success (markdown)."""
    found = []
    for name, changes in rows:
        run_dir = out / name
        results = {}
        for path in sorted(run_dir.glob("eval_nfe*.json")):
            result = read_result(path)
            results[result["nfe"]] = result
        plan = json.loads((run_dir / "plan.json").read_text()) if (run_dir / "plan.json").exists() else {}
        found.append((name, changes, results, plan))
    first, ratio_head = nfe[0], [f"NFE {nfe[0]} / NFE {nfe[-1]}"] if len(nfe) > 1 else []
    found.sort(key=lambda row: -(row[2][first]["success_rate"] if first in row[2] else -1))
    head = ["row", "changes", *(f"NFE {k}" for k in nfe), *ratio_head, "steps", "training min", "final mse"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, changes, results, plan in found:
        cells = [result_cell(results.get(k)) for k in nfe]
        if ratio_head:
            a, b = results.get(nfe[0]), results.get(nfe[-1])
            cells.append(
                f"{a['success_rate'] / b['success_rate']:.2f}" if a and b and b["success_rate"] else "-"
            )
        minutes, mse = training_minutes(out / name), final_mse(out / name)
        switched = ", ".join(f"{k}={v}" for k, v in changes.items()) or "-"
        cells += [
            str(plan.get("train_steps", "-")),
            "-" if minutes is None else f"{minutes:.1f}",
            "-" if mse is None else f"{mse:.4f}",
        ]
        lines.append(f"| {name} | {switched} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--wave", type=int, choices=sorted(WAVES), required=True)
    p.add_argument("--recipe", default="mf_disp", help="preset (dm1.recipe.presets); default mf_disp")
    p.add_argument("--task", default="square")
    p.add_argument(
        "--data",
        default=None,
        help="the demonstrations every row trains on (default: each row's own, as its recipe names them "
        "in --data-dir: rows may change demos or demo_action_noise; missing files are generated first)",
    )
    p.add_argument("--data-dir", default="data")
    p.add_argument("--budget-min", type=float, default=12.0, help="training wall time per row (minutes)")
    p.add_argument("--probe-steps", type=int, default=100, help="steps timed to plan a row's step count")
    p.add_argument("--nfe", type=int, nargs="+", default=[1, 5])
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--only", nargs="+", default=None, help="run only these row names")
    p.add_argument("--shard", default="0/1", help="K/N: run every N-th row starting at K")
    p.add_argument("--collect", action="store_true", help="run nothing; tabulate the finished rows")
    p.add_argument("--calibrate", action="store_true", help="only plan every row's steps (run alone)")
    p.add_argument("--resume", action="store_true", help="continue unfinished rows from their checkpoints")
    p.add_argument("--out", default=None, help="default runs/study_<task>/wave<N>")
    args = p.parse_args(argv)
    shard, shards = (int(x) for x in args.shard.split("/"))
    torch.set_num_threads(args.threads)
    base = preset(args.recipe, args.task).with_(
        nfe=tuple(args.nfe), eval_episodes=args.eval_episodes, num_envs=1, seed=args.seed, mcap_episodes=0
    )
    out = Path(args.out) if args.out else Path("runs") / f"study_{args.task}" / f"wave{args.wave}"
    rows = WAVES[args.wave]
    budget_s = args.budget_min * 60
    for i, (name, changes) in enumerate(rows):
        mine = i % shards == shard and (args.only is None or name in args.only)
        if not (args.calibrate or (mine and not args.collect)):
            continue
        recipe = base.with_(**changes)
        data = Path(args.data) if args.data else runner.demonstrations(recipe, Path(args.data_dir))
        if args.calibrate:
            steps = planned_steps(recipe, out / name, data, budget_s, args.probe_steps)
            print(f"{name}: {steps} steps", flush=True)
        else:
            run_row(recipe, out / name, data, budget_s, args.probe_steps, args.resume)
    text = table(rows, out, tuple(args.nfe))
    print(text)
    if args.collect:
        with atomic_path(out / "study.md") as tmp:
            Path(tmp).write_text(text + "\n")


if __name__ == "__main__":
    main()
