"""Throughput of the scripted experts: low-dim control steps per second, 1 and 2 worker processes.

Each worker process (``spawn``) builds one PickPlaceCan env + expert and rolls out seeded episodes
(reset included, the env's hard reset rebuilds the MuJoCo model every episode); the rate counted is
control steps / rollout seconds, summed over workers running at the same time, with process start-up
excluded. The expert is the observation-driven phase machine of :mod:`dm1.experts.can` (numpy only,
~50 us per action); MuJoCo stepping dominates. Threads: ``torch.set_num_threads(1)`` and
``OMP_NUM_THREADS=1`` in every process; target >= 100 steps/s summed over 2 processes on 2 cores.

Run: ``OMP_NUM_THREADS=1 python -m pytest benchmarks/test_expert_throughput.py --benchmark-enable -s``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time

import pytest

TASK = "can"
EPISODES_PER_WORKER = 3


def _rollout_rate(worker: int) -> tuple[int, float]:
    """Roll out ``EPISODES_PER_WORKER`` episodes in this process: ``(control steps, seconds)``."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    from dm1.experts import demo_seed, make_expert, make_expert_env, run_episode
    from dm1.tasks import get_task

    env = make_expert_env(TASK)
    expert = make_expert(TASK, env)
    keys = get_task(TASK).low_dim_keys
    start, steps = time.perf_counter(), 0
    for episode in range(EPISODES_PER_WORKER):
        steps += run_episode(env, expert, demo_seed(worker, episode), keys, steps_after_success=2).num_samples
    return steps, time.perf_counter() - start


def _steps_per_second(workers: int) -> float:
    with mp.get_context("spawn").Pool(workers) as pool:
        results = pool.map(_rollout_rate, range(workers))
    return sum(steps / seconds for steps, seconds in results)


@pytest.mark.parametrize("workers", [1, 2])
def test_expert_throughput(benchmark, workers):
    rate = benchmark.pedantic(_steps_per_second, args=(workers,), rounds=1, iterations=1)
    benchmark.extra_info["steps_per_s"] = rate
    benchmark.extra_info["workers"] = workers
    print(f"\n{TASK} expert, {workers} worker(s): {rate:.0f} low-dim control steps/s")
    assert rate > 0
