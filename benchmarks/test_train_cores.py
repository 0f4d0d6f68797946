"""Training on several cores of one machine: intra-op threads against DDP processes (issue 20).

One recipe's training loop (``Trainer`` over the ``mf_disp`` Square recipe's objective and network at
its defaults, synthetic batches of Square's shapes: observation ``[256, obs_horizon, 23]``, chunk
``[256, chunk_len, 7]``), timed in fresh processes, interleaved over rounds:

- ``threads_1``: one process, ``torch.set_num_threads(1)``;
- ``threads_N``: one process, ``N`` threads (``N``: every core of the machine; the recipes' default);
- ``ddp_N``: ``torchrun --nproc-per-node N``, one thread per rank, each rank half the batch (DDP, gloo).

Reported: median steps/s of each over the rounds, and the ratios to ``threads_1``. Command (a quiet
machine; nothing else running):

    .venv/bin/python -m pytest benchmarks/test_train_cores.py --benchmark-enable -s

``DM1_BENCH_CORES_STEPS`` / ``DM1_BENCH_CORES_ROUNDS`` set the timed steps (default 150) and rounds
(default 3); the result goes to ``benchmarks/out/train_cores.json``. The worker is this file run as a
script (``python benchmarks/test_train_cores.py --threads T --steps S``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import dm1  # noqa: F401  (before torch, as in dm1's commands: its OpenMP wait policy must come first)

HERE = Path(__file__).resolve()


def _worker(threads: int, steps: int, warmup: int = 20) -> None:
    from dataclasses import replace

    import torch
    from tensordict import TensorDict

    from dm1.nn import build_velocity_net
    from dm1.recipe.presets import preset
    from dm1.recipe.runner import objective, policy_spec
    from dm1.utils.distributed import DistributedContext

    torch.set_num_threads(threads)
    context = DistributedContext.from_env()
    recipe = preset("mf_disp", "square")
    spec = policy_spec(recipe, {"obs_dim": 23, "action_dim": 7})
    rows = context.shard(recipe.training.batch_size)
    batch_size = rows.stop - rows.start
    generator = torch.Generator().manual_seed(context.rank)
    obs_shape, chunk_shape = (batch_size, spec.obs_horizon, 23), (batch_size, spec.chunk_len, 7)

    def batch():
        return TensorDict(
            {
                "observation": torch.rand(obs_shape, generator=generator) * 2 - 1,
                "action": torch.rand(chunk_shape, generator=generator) * 2 - 1,
            },
            [batch_size],
        )

    from dm1.train import Trainer

    torch.manual_seed(0)
    config = recipe.with_(train_steps=warmup + steps).training
    trainer = Trainer(objective(recipe, build_velocity_net(spec)), batch, config, distributed=context)
    trainer.config = replace(config, train_steps=warmup)  # the schedule stays the whole run's
    trainer.run()
    trainer.config = config
    context.barrier()
    tic = time.perf_counter()
    trainer.run()
    context.barrier()
    rate = steps / (time.perf_counter() - tic)
    if context.is_main:
        print(json.dumps({"steps_per_s": rate, "world_size": context.world_size, "threads": threads}))
    context.close()


def _launch(kind: str, cores: int, steps: int) -> float:
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    script = [str(HERE), "--steps", str(steps)]
    if kind.startswith("ddp"):
        cmd = [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc-per-node",
            str(cores),
            *script,
            "--threads",
            "1",
        ]
    else:
        cmd = [sys.executable, *script, "--threads", str(1 if kind == "threads_1" else cores)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])["steps_per_s"]


def test_train_cores(benchmark):
    from dm1.cli.types import available_cores
    from timing import benchmark_rates, write_result

    cores = available_cores()
    steps = int(os.environ.get("DM1_BENCH_CORES_STEPS", "150"))
    rounds = int(os.environ.get("DM1_BENCH_CORES_ROUNDS", "3"))
    kinds = ["threads_1", f"threads_{cores}", f"ddp_{cores}"]
    payload = benchmark_rates(
        benchmark,
        lambda kind: _launch(kind, cores, steps),
        kinds,
        rounds,
        machine=f"{cores} cores",
        recipe="mf_disp square, defaults, batch 256",
        timed_steps=steps,
    )
    medians = payload["median_steps_per_s"]
    payload |= {
        "over_threads_1": {kind: medians[kind] / medians["threads_1"] for kind in kinds},
    }
    write_result("train_cores", payload)
    benchmark.extra_info.update(payload["over_threads_1"])


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="worker: time the recipe's training loop")
    parser.add_argument(
        "--threads", type=int, default=None, help="default: dm1's (dm1.cli.types.default_threads)"
    )
    parser.add_argument("--steps", type=int, default=150)
    args = parser.parse_args()
    if args.threads is None:
        from dm1.cli.types import default_threads

        args.threads = default_threads()
    _worker(args.threads, args.steps)
