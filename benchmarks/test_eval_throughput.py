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

import pytest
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


@pytest.fixture(scope="module", params=[1, 2], ids=["1env", "2workers"])
def chunked(request):
    """(actor, env, timed policy) for num_envs = request.param."""
    timed = TimedPolicy(TensorDictModule(MLPChunkPolicy(), in_keys=["observation"], out_keys=["action"]))
    run = execute_chunks(timed, make_env("lift", num_envs=request.param, seed=0), act_steps=CHUNK)
    run.env.rollout(5, run.actor)  # start the workers
    yield request.param, run, timed
    run.env.close()


@torch.no_grad()
def _rollout(run, timed) -> tuple[float, float]:
    """(env steps/s, policy time fraction) of one rollout of STEPS_PER_ENV steps per env."""
    timed.durations.clear()
    start = time.perf_counter()
    td = run.env.rollout(STEPS_PER_ENV, run.actor, break_when_any_done=False)
    wall = time.perf_counter() - start
    return td.numel() / wall, sum(timed.durations) / wall


def test_rollout_throughput(benchmark, chunked):
    num_envs, run, timed = chunked
    measured = []
    benchmark.pedantic(lambda: measured.append(_rollout(run, timed)), rounds=3, iterations=1)
    steps_per_s = sorted(m[0] for m in measured)[len(measured) // 2]
    fraction = sorted(m[1] for m in measured)[len(measured) // 2]
    benchmark.extra_info.update(num_envs=num_envs, env_steps_per_s=steps_per_s, policy_time_fraction=fraction)
    print(f"\nnum_envs={num_envs}: {steps_per_s:.1f} env steps/s, policy time fraction {fraction:.3%}")
    assert steps_per_s > 0
