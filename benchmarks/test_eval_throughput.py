"""Evaluation throughput: env steps/s with 1 vs 2 worker processes, and the policy's share of rollout time.

Run (benchmarks are disabled by default in pyproject's addopts)::

    cd /work/main && . .venv/bin/activate
    OMP_NUM_THREADS=1 MUJOCO_GL=egl python -m pytest benchmarks/test_eval_throughput.py \\
        --benchmark-enable --benchmark-columns=mean,stddev,rounds -p no:logging -s

Setup: lift, low-dim observations, ``torch.set_num_threads(1)`` (workers: ``OMP_NUM_THREADS=1`` and one
thread), a 2-layer MLP (width 256) writing 4-step chunks executed open loop (``act_steps=4``). Each round
runs :func:`dm1.eval.evaluate` with ``num_envs=1`` (in-process) and ``num_envs=2`` (one worker process
per env, each with its own copy of the policy), one episode of ``HORIZON`` steps per env, and reads its
``env_steps_per_s`` and ``policy_time_fraction``; env construction and worker start-up are not timed.
Targets: 2 workers >= 1.7x the steps/s of 1 env; policy time <= 10% of the rollout wall time. The measured
numbers are printed and stored in the benchmark's ``extra_info``.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from dm1.eval import EvalResult, EvalSetup, evaluate

torch.set_num_threads(1)

HORIZON = 400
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


def _policy() -> TensorDictModule:
    torch.manual_seed(0)
    return TensorDictModule(MLPChunkPolicy(), in_keys=["observation"], out_keys=["action"])


def _evaluate(policy: TensorDictModule, num_envs: int) -> EvalResult:
    """One episode of HORIZON steps per env (the random MLP does not succeed, so none ends early)."""
    setup = EvalSetup(
        "lift", episodes=num_envs, num_envs=num_envs, max_episode_steps=HORIZON, act_steps=CHUNK
    )
    return evaluate(policy, setup)


def _median(values: list[float]) -> float:
    return sorted(values)[len(values) // 2]


def test_rollout_throughput(benchmark):
    """1 env and 2 workers, interleaved round by round so that both see the same machine load."""
    policy = _policy()
    rounds: list[tuple[EvalResult, EvalResult]] = []
    benchmark.pedantic(
        lambda: rounds.append((_evaluate(policy, 1), _evaluate(policy, 2))), rounds=3, iterations=1
    )
    one = _median([r[0].env_steps_per_s for r in rounds])
    two = _median([r[1].env_steps_per_s for r in rounds])
    speedup = _median([r[1].env_steps_per_s / r[0].env_steps_per_s for r in rounds])
    fraction = _median([r[0].policy_time_fraction for r in rounds])
    fraction_2 = _median([r[1].policy_time_fraction for r in rounds])
    benchmark.extra_info.update(
        steps_per_s_1env=one,
        steps_per_s_2workers=two,
        speedup=speedup,
        policy_time_fraction=fraction,
        policy_time_fraction_2workers=fraction_2,
    )
    print(
        f"\n1 env: {one:.1f} steps/s, 2 workers: {two:.1f} steps/s, speedup {speedup:.2f}x; "
        f"policy time fraction {fraction:.2%} (1 env), {fraction_2:.2%} (2 workers)"
    )
    assert all(r.episode_length == [HORIZON] * len(r.episode_length) for pair in rounds for r in pair)
    assert one > 0 and two > 0
