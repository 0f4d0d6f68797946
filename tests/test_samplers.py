"""Samplers: exact endpoints with exact velocities, reproducibility, bounds, step validation."""

from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from analytic_flows import gaussian_batch
from dm1.samplers import EulerSampler, MeanFlowSampler, ShortCutSampler


def endpoint(net, td, noise):
    """Exact flow map from noise at t = 1 to t = 0: a = mu + sigma * eps."""
    return net.mean(td["observation"]) + net.sigma * noise


@settings(deadline=None, max_examples=20)
@given(
    seed=st.integers(0, 2**31 - 1),
    steps=st.sampled_from([1, 2, 3, 5, 8, 16, 128]),
    sigma=st.sampled_from([0.0, 0.5, 2.0]),
    sampler_cls=st.sampled_from([MeanFlowSampler, ShortCutSampler]),
)
def test_average_velocity_samplers_are_exact_for_every_k(seed, steps, sigma, sampler_cls):
    net, td = gaussian_batch(seed, 8, sigma=sigma)
    noise = torch.randn(8, 3, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    out = sampler_cls(steps, action_bounds=None)(td.exclude("action"), net, noise)
    torch.testing.assert_close(out["action"], endpoint(net, td, noise), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("steps", [1, 2, 4, 5, 32])
def test_euler_is_exact_on_straight_paths(steps):
    net, td = gaussian_batch(0, 8, sigma=0.0)  # Dirac data: every path is a straight line
    noise = torch.randn(8, 3, 2, dtype=torch.float64)
    out = EulerSampler(steps, action_bounds=None)(td.exclude("action"), net, noise)
    torch.testing.assert_close(out["action"], endpoint(net, td, noise))


def test_euler_converges_on_curved_paths():
    net, td = gaussian_batch(0, 64, sigma=2.0)
    noise = torch.randn(64, 3, 2, dtype=torch.float64)
    errors = [
        (
            EulerSampler(k, action_bounds=None)(td.exclude("action"), net, noise)["action"]
            - endpoint(net, td, noise)
        )
        .abs()
        .max()
        for k in (2, 8, 32, 128)
    ]
    assert errors[0] > 1e-2
    assert all(a > 1.5 * b for a, b in itertools.pairwise(errors))


def test_generator_reproducibility_and_bounds():
    net, td = gaussian_batch(1, 16, sigma=3.0)
    obs = td.exclude("action")
    sampler = MeanFlowSampler(1)
    a = sampler(obs.clone(), net, action_shape=(3, 2), generator=torch.Generator().manual_seed(5))["action"]
    b = sampler(obs.clone(), net, action_shape=(3, 2), generator=torch.Generator().manual_seed(5))["action"]
    c = sampler(obs.clone(), net, action_shape=(3, 2), generator=torch.Generator().manual_seed(6))["action"]
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)
    assert a.min() >= -1 and a.max() <= 1 and (a.abs() == 1).any()


def test_nfe_equals_steps():
    net, td = gaussian_batch(2, 4)
    calls = []
    net.register_forward_hook(lambda *args: calls.append(1))
    for k in (1, 5, 128):
        calls.clear()
        EulerSampler(k)(td.exclude("action"), net, action_shape=(3, 2))
        assert len(calls) == k


def test_step_validation_and_errors():
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="nfe"):
            MeanFlowSampler(bad)
    sampler = MeanFlowSampler(2)
    sampler.nfe = 64
    assert sampler.nfe == 64
    net, td = gaussian_batch(3, 4)
    with pytest.raises(ValueError, match="noise"):
        sampler(td.exclude("action"), net)
    with pytest.raises(ValueError, match="sampler key"):
        sampler.set_keys(bogus="x")
