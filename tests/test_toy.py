"""End to end on the 2-D toy: a one-step MeanFlow policy reaches every mode at 1 NFE."""

from __future__ import annotations

import torch

from dm1.toy import ToyMixture, evaluate_toy, mode_coverage, sliced_wasserstein
from dm1.toy.demo import train_toy_policy


def test_metrics_detect_collapse_and_dropped_modes():
    toy = ToyMixture()
    c = torch.tensor([0.3])
    modes = toy.modes(c)[0]
    samples = toy.sample_actions(c.expand(800))[:, 0]
    assert mode_coverage(samples, modes, toy.std)[0] == 1.0
    assert mode_coverage(torch.zeros(800, 2), modes, toy.std) == (0.0, 0.0)  # collapsed to the mean
    assert mode_coverage(samples[samples[:, 0] > 0], modes, toy.std)[0] < 1.0
    other = toy.sample_actions(c.expand(800))[:, 0]
    assert sliced_wasserstein(samples, other) < 0.3 * sliced_wasserstein(samples, torch.zeros(800, 2))


def test_one_step_meanflow_reaches_every_mode():
    toy = ToyMixture()
    policy = train_toy_policy("mf", toy, train_steps=1500, seed=0)
    metrics = evaluate_toy(policy, toy, nfe=1, conditions=6, samples=400)
    assert metrics["mode_coverage"] == 1.0, metrics
    assert metrics["precision"] > 0.3, metrics
