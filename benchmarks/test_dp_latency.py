"""Latency per action chunk of the recipes' policies, one observation, one torch thread: MF + Disp at 1
NFE against Diffusion Policy (the ``dp`` / ``dp_image`` preset's U-Net) with DDPM at 100 steps and DDIM
at 10 and 1, on low-dim Square and Transport and on image Can (two 84x84 cameras).

Command: ``.venv/bin/python -m pytest benchmarks/test_dp_latency.py --benchmark-enable -s`` (alone on the
machine). Medians of interleaved rounds and their ratios to MF + Disp's go to
``benchmarks/out/dp_latency[_<task>].json``; the issue's target is DDPM-100 at >= 50x MF + Disp's 1-NFE
latency.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from dm1.envs import image_key
from dm1.nn import build_policy
from dm1.recipe.presets import preset
from dm1.recipe.runner import policy_spec
from dm1.tasks import get_task
from timing import interleaved_medians, write_result

#: (task, MF + Disp preset, DP preset, result file) of each row of docs/results.md's comparison
CASES = [
    ("square", "mf_disp", "dp", "dp_latency"),
    ("transport", "mf_disp", "dp", "dp_latency_transport"),
    ("can", "mf_disp_image", "dp_image", "dp_latency_can_image"),
]


def _policy(name: str, task: str, sampler: str | None = None, nfe: int | None = None):
    torch.manual_seed(0)
    recipe = preset(name, task)
    spec_of_task = get_task(task)
    obs_dim = spec_of_task.observation_dim(recipe.data.obs)
    spec = policy_spec(recipe, {"obs_dim": obs_dim, "action_dim": spec_of_task.action_dim})
    policy = build_policy(spec).eval()
    if sampler is not None:
        policy.use_sampler(sampler, nfe)
    obs = {"observation": torch.randn(spec.obs_horizon, obs_dim)}
    size = recipe.data.image_size
    for camera in spec.cameras:
        obs[image_key(camera)] = torch.randint(0, 256, (spec.obs_horizon, 3, size, size), dtype=torch.uint8)
    return policy, TensorDict(obs, [])


@pytest.mark.parametrize(("task", "one_step", "dp", "name"), CASES, ids=[c[3] for c in CASES])
def test_one_step_policies_are_at_least_50x_faster_than_ddpm_100(threads, task, one_step, dp, name):
    rows = {
        "mf_disp 1 NFE": _policy(one_step, task),
        "dp ddpm 100": _policy(dp, task),
        "dp ddim 10": _policy(dp, task, "ddim", 10),
        "dp ddim 1": _policy(dp, task, "ddim", 1),
    }
    med = interleaved_medians({k: (lambda p=p, o=o: p(o.clone())) for k, (p, o) in rows.items()}, rounds=15)
    base = med["mf_disp 1 NFE"]
    ratios = {k: v / base for k, v in med.items()}
    write_result(
        name,
        {
            "task": task,
            "threads": threads,
            "batch": 1,
            "median_ms": {k: v * 1e3 for k, v in med.items()},
            "ratio_to_mf_disp": ratios,
        },
    )
    print({k: f"{v * 1e3:.2f} ms ({ratios[k]:.1f}x)" for k, v in med.items()})
    assert ratios["dp ddpm 100"] >= 50
