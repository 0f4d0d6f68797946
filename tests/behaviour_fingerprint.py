"""Behaviour fingerprint for refactors: run it before and after, and compare the two JSON files.

Each of the presets ``mf``, ``mf_disp``, ``mf_cos``, ``sc``, ``rf`` trains 200 steps on 5 scripted Lift
demonstrations (seed 0, 1 torch thread) and is evaluated on 3 episodes at 1 NFE; the fingerprint is
the SHA-256 over every tensor of the checkpoint (weights, EMA, optimizer state) and the evaluation's
episode lengths and returns. What each task defines is fingerprinted too, without training: every preset's
recipe on every task (all fields), each task's environment settings, observation pose slices and expert
class, and the expert's first 20 actions on one scene of each task. Demonstrations are generated into DATA once and reused, so run both sides
with the same DATA (and compare freshly generated demonstrations separately, as the 0.2.0 note did)::

    MUJOCO_GL=egl python tests/behaviour_fingerprint.py /tmp/fp/before /tmp/fp/data    # old code
    MUJOCO_GL=egl python tests/behaviour_fingerprint.py /tmp/fp/after /tmp/fp/data     # new code
    diff /tmp/fp/before/fingerprint.json /tmp/fp/after/fingerprint.json

About 6 minutes on one core.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import torch

from dm1.recipe import run
from dm1.recipe.presets import PRESETS as ALL_PRESETS
from dm1.recipe.presets import preset
from dm1.utils.digest import nested_tensors

PRESETS = ("mf", "mf_disp", "mf_cos", "sc", "rf")


def expert_actions(task: str, steps: int = 20) -> list[list[float]]:
    """The scripted expert's first ``steps`` actions on the scene of seed 0 (knobs drawn from seed 0)."""
    import numpy as np

    from dm1.experts import make_expert, make_expert_env, reset_with_seed

    env = make_expert_env(task)
    try:
        obs = reset_with_seed(env, 0)
        expert = make_expert(task, env)
        expert.reset(np.random.default_rng(0))
        actions = []
        for _ in range(steps):
            action = expert.act(obs)
            actions.append([round(float(a), 6) for a in action])
            obs, *_ = env.step(action)
        return actions
    finally:
        env.close()


#: the TaskSpec fields every task had before the task refactor (issue 41), compared field by field
SPEC_FIELDS = (
    "name",
    "env_name",
    "robots",
    "max_episode_steps",
    "low_dim_keys",
    "obs_dim",
    "cameras",
    "env_kwargs",
)


def task_prints() -> dict:
    """Per task: its spec's fields, every preset's recipe on it (all fields), its pose slices in both
    observation modes, its expert's class and first actions."""
    from dm1.experts import make_expert, make_expert_env
    from dm1.rollout_log.episodes import observation_pose_slices
    from dm1.tasks import TASKS

    out = {}
    for task, spec in TASKS.items():
        env = make_expert_env(task)
        expert = type(make_expert(task, env)).__name__
        env.close()
        out[task] = {
            "spec": {field: repr(getattr(spec, field)) for field in SPEC_FIELDS},
            "presets": {
                name: json.loads(json.dumps(preset(name, task).flat(), default=str)) for name in ALL_PRESETS
            },
            "pose_slices": {mode: repr(observation_pose_slices(task, mode)) for mode in ("low_dim", "image")},
            "expert": expert,
            "expert_actions": expert_actions(task),
        }
    return out


def main(out: Path, data: Path) -> dict:
    torch.set_num_threads(1)
    prints = {}
    for name in PRESETS:
        recipe = preset(name, "lift").with_(
            demos=5, train_steps=200, batch_size=64, warmup_steps=20, nfe=(1,), eval_episodes=3,
            max_episode_steps=60, num_envs=1, seed=0,
        )  # fmt: skip
        [result] = run(recipe, out / name, data)
        digest = hashlib.sha256()
        for key, tensor in nested_tensors(torch.load(out / name / "checkpoint.pt", weights_only=True)):
            digest.update(key.encode())
            digest.update(tensor.detach().contiguous().cpu().numpy().tobytes())
        prints[name] = {
            "tensors": digest.hexdigest(),
            "episode_length": result["episode_length"],
            "episode_return": result["episode_return"],
        }
    prints["tasks"] = task_prints()
    (out / "fingerprint.json").write_text(json.dumps(prints, indent=1))
    return prints


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), Path(sys.argv[2])), indent=1))
