"""Training beside another CPU-bound process (issue 42, item 1): how much of its alone step rate a recipe's
training loop keeps when one busy process shares the machine.

The loop is ``benchmarks/test_train_cores.py``'s worker (the ``mf_disp`` Square recipe's objective and
network at their defaults, synthetic batches of Square's shapes, batch 256), timed in fresh processes,
interleaved over rounds, under these conditions:

- ``alone_dm1`` / ``busy_dm1``: alone / beside one busy loop (a Python process spinning on one core), at
  dm1's defaults: every core's threads, OpenMP's sleeping waits (``dm1/__init__.py``);
- ``alone_spin`` / ``busy_spin``: the same with libgomp's own spin-then-sleep waits
  (``GOMP_SPINCOUNT=300000``, its default: what dm1 ran before it chose);
- ``alone_t1`` / ``busy_t1``: one thread (no OpenMP team, nothing to wait for);
- ``alone_eval`` / ``busy_eval``: ``dm1-eval``'s workers (2 env processes, 1 NFE, environment steps/s),
  and ``alone_finetune`` / ``busy_finetune``: a fine-tuning run's collectors and learner (2 env workers,
  PPO; environment steps/s), both at dm1's defaults (``benchmarks/contention_workloads.py``).

Reported: median steps/s of each, each policy's and workload's busy / alone ratio (the target: each keeps
>= 0.40 of its alone rate), and every training condition over ``alone_spin`` (what dm1 gave up alone for
it).
Command (nothing else running; the busy loop is the benchmark's own)::

    .venv/bin/python -m pytest benchmarks/test_contention.py --benchmark-enable -s

``DM1_BENCH_CONTENTION_STEPS`` / ``_ROUNDS`` set the timed steps (default 100) and rounds (default 3);
the result goes to ``benchmarks/out/contention.json``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

TRAINING = Path(__file__).resolve().with_name("test_train_cores.py")
WORKLOADS = Path(__file__).resolve().with_name("contention_workloads.py")
BUSY_LOOP = "while True: pass"
#: the training loop's OpenMP policies: name -> (environment changes, --threads or None for dm1's default)
TRAINING_POLICIES = {"dm1": ({}, None), "spin": ({"GOMP_SPINCOUNT": "300000"}, None), "t1": ({}, 1)}
#: what else is timed beside the training loop, at dm1's defaults
OTHER_WORKLOADS = ("eval", "finetune")

#: condition -> (busy loop beside it, environment changes, the worker's arguments without --steps)
CONDITIONS = {
    **{
        f"{where}_{policy}": (where == "busy", env, [str(TRAINING), *(["--threads", str(t)] if t else [])])
        for policy, (env, t) in TRAINING_POLICIES.items()
        for where in ("alone", "busy")
    },
    **{
        f"{where}_{workload}": (where == "busy", {}, [str(WORKLOADS), workload])
        for workload in OTHER_WORKLOADS
        for where in ("alone", "busy")
    },
}


@contextmanager
def _busy(enabled: bool):
    process = subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) if enabled else None
    try:
        yield
    finally:
        if process is not None:
            process.kill()
            process.wait()


def _launch(condition: str, steps: int) -> float:
    busy, changes, args = CONDITIONS[condition]
    unset = ("OMP_NUM_THREADS", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT")
    env = {k: v for k, v in os.environ.items() if k not in unset} | changes
    cmd = [sys.executable, *args] + (["--steps", str(steps)] if args[0] == str(TRAINING) else [])
    with _busy(busy):
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])["steps_per_s"]


def test_contention(benchmark):
    from dm1.cli.types import available_cores
    from timing import benchmark_rates, write_result

    steps = int(os.environ.get("DM1_BENCH_CONTENTION_STEPS", "100"))
    rounds = int(os.environ.get("DM1_BENCH_CONTENTION_ROUNDS", "3"))

    payload = benchmark_rates(
        benchmark,
        lambda condition: _launch(condition, steps),
        list(CONDITIONS),
        rounds,
        machine=f"{available_cores()} cores; the benchmark's own busy loop is the only other process",
        recipe="mf_disp square, defaults, batch 256",
        timed_steps=steps,
        other_workloads="eval: zoo/square_mf_disp.pt, 2 env workers, 4 episodes of <= 150 steps; finetune: "
        "the same policy, 2 env workers, 3 PPO iterations of 100 decisions (env steps/s after the first)",
    )
    medians = payload["median_steps_per_s"]
    payload |= {
        "busy_over_alone": {
            name: medians[f"busy_{name}"] / medians[f"alone_{name}"]
            for name in (*TRAINING_POLICIES, *OTHER_WORKLOADS)
        },
        "over_alone_spin": {
            f"{where}_{policy}": medians[f"{where}_{policy}"] / medians["alone_spin"]
            for policy in TRAINING_POLICIES
            for where in ("alone", "busy")
        },
    }
    write_result("contention", payload)
    benchmark.extra_info.update(payload["busy_over_alone"])
