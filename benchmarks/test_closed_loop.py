"""The real-time claim, measured (issue 40, item 3): a closed control loop of an image policy, 1 thread.

The loop is what a robot runs: observe (render the cameras, read the arm's proprioception), call the
policy on the raw observation (normalise, encode, sample, de-normalise: the AOTInductor-compiled
``torch.export`` program of :func:`~dm1.deploy.export_policy`, the fast deployed form), execute the
chunk's first ``act_steps`` actions in the simulator, observe again. Policies: the zoo's image MF + Disp
policy of each task at 1 NFE, and ReFlow's sampler at 128 Euler steps in the same loop (on Can the zoo's
ReFlow policy; on Square, which has no image ReFlow policy in the zoo, the MF + Disp network under the
same 128-step Euler sampler, whose cost is ReFlow's: the same network evaluated 128 times).

The env is :class:`~dm1.envs.RobosuiteGymEnv`, the one ``dm1-eval`` steps: it renders both cameras at
every control step (:class:`~dm1.envs.camera.CameraRenderer`, Mesa's software EGL here, no GPU); that
rendering is timed apart and reported beside the loop, which excludes it (a robot's cameras deliver the
frames). Per configuration, ``DM1_BENCH_LOOP_STEPS`` control steps (default 400; episodes restart at
success or at the task's limit, resets not timed):

- ``policy_ms_per_decision``: median of the compiled program's calls (the observation tensors built
  from the env's arrays included);
- ``sim_ms_per_step``: median of ``env.step`` less its rendering;
- ``render_ms_per_step``: median of the rendering inside ``env.step``;
- ``loop_hz``: control steps per second of everything but the rendering (policy + simulation + glue);
  ``loop_hz_with_rendering``: the same with it.

Targets (issue 40): the 1-NFE policy <= 5 ms per decision, its loop >= 50 Hz without rendering.
Command (nothing else running; ~10 minutes, most of it AOTInductor compiling four programs)::

    MUJOCO_GL=egl .venv/bin/python -m pytest benchmarks/test_closed_loop.py --benchmark-enable -s

The result goes to ``benchmarks/out/closed_loop.json``.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dm1.cli.types import torch_threads
from dm1.deploy import compile_program, export_policy
from dm1.envs import RobosuiteGymEnv
from dm1.eval import load_policy
from dm1.tasks import get_task

ZOO = Path(__file__).resolve().parents[1] / "zoo"
#: task -> (the 1-NFE policy, the ReFlow policy run at 128 Euler steps)
POLICIES = {
    "can": ("can_image_mf_disp.pt", "can_image_rf.pt"),
    "square": ("square_image_mf_disp.pt", "square_image_mf_disp.pt"),
}
#: label -> (which of the two policies, sampler, NFE)
CONFIGS = {"MF(1)": (0, "meanflow", 1), "RF(128)": (1, "euler", 128)}
POLICY_MS_TARGET, LOOP_HZ_TARGET = 5.0, 50.0


class _TimedRendering:
    """Wraps an env's camera rendering and keeps the seconds of each call."""

    def __init__(self, env: RobosuiteGymEnv) -> None:
        self.seconds: list[float] = []
        self._render = env._images
        env._images = self

    def __call__(self) -> dict[str, np.ndarray]:
        tic = time.perf_counter()
        images = self._render()
        self.seconds.append(time.perf_counter() - tic)
        return images


def _compiled(task: str, config: str, tmp_path: Path):
    which, sampler, nfe = CONFIGS[config]
    loaded = load_policy(ZOO / POLICIES[task][which])
    loaded.policy.use_sampler(sampler, nfe)
    program = export_policy(loaded.policy, loaded.normalizer, loaded.spec)
    path = compile_program(program, tmp_path / f"{task}_{config.replace('(', '').replace(')', '')}.pt2")
    return torch._inductor.aoti_load_package(str(path)), loaded.spec


def _run_loop(program, spec, task: str, steps: int) -> dict:
    act_steps = spec.act_steps or spec.chunk_len
    env = RobosuiteGymEnv(
        get_task(task), spec.cameras, spec.image_size, get_task(task).max_episode_steps, seed=0
    )
    rendering = _TimedRendering(env)
    obs, _ = env.reset()
    history: list[dict[str, np.ndarray]] = [obs] * spec.obs_horizon
    policy_s, step_s, loop_s, render_s, done_steps, episodes, successes = [], [], 0.0, 0.0, 0, 0, 0
    while done_steps < steps:
        tic = time.perf_counter()
        observation = {
            key: torch.from_numpy(np.stack([frame[key] for frame in history]))[None] for key in history[0]
        }
        chunk = program(observation, torch.randn(1, spec.chunk_len, spec.action_dim))[0].numpy()
        policy_s.append(time.perf_counter() - tic)
        loop_s += policy_s[-1]
        for action in chunk[:act_steps]:
            rendered = len(rendering.seconds)
            tic = time.perf_counter()
            obs, _, terminated, truncated, _ = env.step(action)
            history = [*history[1:], obs]
            seconds = time.perf_counter() - tic
            render = sum(rendering.seconds[rendered:])
            step_s.append(seconds - render)
            loop_s += seconds - render
            render_s += render
            done_steps += 1
            if terminated or truncated:
                episodes, successes = episodes + 1, successes + bool(terminated)
                obs, _ = env.reset()
                history = [obs] * spec.obs_horizon
                break
    env.close()
    return {
        "control_steps": done_steps,
        "decisions": len(policy_s),
        "act_steps": act_steps,
        "episodes_ended": episodes,
        "successes": successes,
        "policy_ms_per_decision": 1e3 * statistics.median(policy_s),
        "sim_ms_per_step": 1e3 * statistics.median(step_s),
        "render_ms_per_step": 1e3 * statistics.median(rendering.seconds),
        "loop_hz": done_steps / loop_s,
        "loop_hz_with_rendering": done_steps / (loop_s + render_s),
    }


@pytest.mark.parametrize("task", list(POLICIES))
def test_closed_loop(task, tmp_path, benchmark):
    from timing import OUT_DIR, write_result

    steps = int(os.environ.get("DM1_BENCH_LOOP_STEPS", "400"))
    with torch_threads(1), torch.no_grad():
        programs = {config: _compiled(task, config, tmp_path) for config in CONFIGS}
        rows = benchmark.pedantic(
            lambda: {
                config: _run_loop(program, spec, task, steps) for config, (program, spec) in programs.items()
            },
            rounds=1,
            iterations=1,
        )
    path = OUT_DIR / "closed_loop.json"
    payload = json.loads(path.read_text()) if path.exists() else {}  # one entry per task
    payload |= {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "threads": 1,
        "renderer": f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}",
        task: rows,
    }
    write_result("closed_loop", payload)
    mf = rows["MF(1)"]
    assert mf["policy_ms_per_decision"] <= POLICY_MS_TARGET, mf
    assert mf["loop_hz"] >= LOOP_HZ_TARGET, mf
