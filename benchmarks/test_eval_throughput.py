"""Evaluation throughput: env steps/s with 1 vs 2 worker processes, and the policy's share of rollout time.

Run (benchmarks are disabled by default in pyproject's addopts)::

    cd /work/main && . .venv/bin/activate
    OMP_NUM_THREADS=1 MUJOCO_GL=egl python -m pytest benchmarks/test_eval_throughput.py \\
        --benchmark-enable --benchmark-columns=mean,stddev,rounds -p no:logging -s

Setup: lift, low-dim observations, horizon 400, ``torch.set_num_threads(1)`` (and ``OMP_NUM_THREADS=1``
for the workers), a 2-layer MLP (width 256) writing 4-step chunks executed open loop (``act_steps=4``)
through :func:`dm1.envs.execute_chunks`. ``num_envs=1`` is the plain in-process env, ``num_envs=2`` a
``ParallelEnv`` of 2 worker processes; env construction is not timed. Targets: 2 workers >= 1.7x the
steps/s of 1 env; policy time <= 10% of the rollout wall time. The measured numbers are printed and
stored in each benchmark's ``extra_info``.
"""

from __future__ import annotations

import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from dm1.envs import execute_chunks, make_env
from dm1.eval.timing import TimedPolicy

torch.set_num_threads(1)

STEPS_PER_ENV = 200
CHUNK, ACTION_DIM, OBS_DIM = 4, 7, 19


class MLPChunkPolicy(nn.Module):
    """observation [*B, 1, 19] -> chunk [*B, 4, 7] in [-1, 1]."""

    def __init__(self, width: int = 256) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(OBS_DIM, width),
            nn.Mish(),
            nn.Linear(width, width),
            nn.Mish(),
            nn.Linear(width, CHUNK * ACTION_DIM),
        )

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(observation[..., -1, :])).unflatten(-1, (CHUNK, ACTION_DIM))


def _chunked(num_envs: int):
    """(actor, env, timed policy) for ``num_envs`` envs, with the workers started."""
    timed = TimedPolicy(TensorDictModule(MLPChunkPolicy(), in_keys=["observation"], out_keys=["action"]))
    run = execute_chunks(timed, make_env("lift", num_envs=num_envs, seed=0), act_steps=CHUNK)
    run.env.rollout(5, run.actor)
    return run, timed


@torch.no_grad()
def _rollout(run, timed) -> tuple[float, float]:
    """(env steps/s, policy time fraction) of one rollout of STEPS_PER_ENV steps per env."""
    timed.durations.clear()
    start = time.perf_counter()
    td = run.env.rollout(STEPS_PER_ENV, run.actor, break_when_any_done=False)
    wall = time.perf_counter() - start
    return td.numel() / wall, sum(timed.durations) / wall


def _median(values: list[float]) -> float:
    return sorted(values)[len(values) // 2]


def test_rollout_throughput(benchmark):
    """1 env and 2 workers, interleaved round by round so that both see the same machine load."""
    single, parallel = _chunked(1), _chunked(2)
    rounds: list[tuple[tuple[float, float], tuple[float, float]]] = []
    try:
        benchmark.pedantic(
            lambda: rounds.append((_rollout(*single), _rollout(*parallel))), rounds=3, iterations=1
        )
    finally:
        single[0].env.close()
        parallel[0].env.close()
    one = _median([r[0][0] for r in rounds])
    two = _median([r[1][0] for r in rounds])
    speedup = _median([r[1][0] / r[0][0] for r in rounds])
    fraction = _median([r[0][1] for r in rounds])
    benchmark.extra_info.update(
        steps_per_s_1env=one, steps_per_s_2workers=two, speedup=speedup, policy_time_fraction=fraction
    )
    print(
        f"\n1 env: {one:.1f} steps/s, 2 workers: {two:.1f} steps/s, speedup {speedup:.2f}x; "
        f"policy time fraction (1 env) {fraction:.2%}"
    )
    assert one > 0 and two > 0
