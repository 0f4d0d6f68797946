"""A fast guard on the learner itself: the recipes' default MeanFlow fits a one-step chunk map.

Closed-loop success on Can fell from 0.98 to 0.04 with dm1's former learner (``studies/history.md``,
"The learner") while every unit test passed. This trains the recipes' default learner (network,
objective, optimiser, EMA; width and data shrunk to a CPU budget) for 800 steps on a fixed synthetic
task, an observation-to-chunk map of Can's shape, and bounds the 1-NFE error of its samples. The former
learner, trained the same way, is the negative control: measured median RMS errors over seeds 0-2 are
0.108-0.110 for issue 8's defaults (0.099 at seed 0 for today's, with the Square study's schedule and
step) and 0.178-0.198 for the former learner, so the threshold 0.14 has a margin on both sides.
"""

from __future__ import annotations

import pytest
import torch
from learner_ablation import FORMER_DEFAULTS

from dm1.nn import build_policy, build_velocity_net
from dm1.recipe import Recipe, objective, policy_spec
from dm1.toy import ChunkMixture
from dm1.train import LogConfig, train

THRESHOLD = 0.14
TOY = ChunkMixture(n_modes=1, obs_dim=8)


def one_step_error(recipe: Recipe, seed: int = 0) -> float:
    """Median over 1000 held-out observations of the RMS distance of a 1-NFE chunk to the true one."""
    torch.manual_seed(seed)
    spec = policy_spec(recipe, {"obs_dim": TOY.obs_dim, "action_dim": TOY.action_dim})
    net = build_velocity_net(spec)
    gen = torch.Generator().manual_seed(seed)
    log = LogConfig(log_every=recipe.training.train_steps)
    result = train(
        objective(recipe, net), lambda: TOY.sample(recipe.training.batch_size, gen), recipe.training, log=log
    )
    policy = build_policy(spec, result.ema.module)
    policy.generator = torch.Generator().manual_seed(seed + 1)
    test = TOY.sample(1000, torch.Generator().manual_seed(10_000 + seed))
    chunks = policy(test.select("observation").copy())["action"]
    truth = TOY.modes(test["observation"][:, 0])[:, 0]
    return float((chunks - truth).pow(2).flatten(1).mean(1).sqrt().median())


DEFAULT = Recipe("guard", task="can").with_(objective="meanflow", train_steps=800)


@pytest.mark.slow
def test_default_learner_fits_the_one_step_map():
    assert one_step_error(DEFAULT) < THRESHOLD


@pytest.mark.slow
def test_former_learner_misses_the_threshold():
    former = DEFAULT.with_(**(FORMER_DEFAULTS | {"warmup_steps": 80}))  # its warmup, scaled to the run
    assert one_step_error(former) > THRESHOLD
