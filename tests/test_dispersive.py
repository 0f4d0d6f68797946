"""Dispersive regularizers: invariants, ordering, gradients (shared checks for all four)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dm1.losses import Covariance, Hinge, InfoNCECosine, InfoNCEL2

REGULARIZERS = {
    "infonce_l2": lambda: InfoNCEL2(0.5),
    "infonce_l2_raw": lambda: InfoNCEL2(0.5, normalize=False),
    "infonce_cos": lambda: InfoNCECosine(0.5),
    "hinge": lambda: Hinge(margin=1.0),
    "covariance": lambda: Covariance(lambda_var=1.0, sigma_min=1.0),
}
TRANSLATION_INVARIANT = ["infonce_l2", "infonce_l2_raw", "hinge", "covariance"]
COLLAPSE_IS_MAXIMUM = ["infonce_l2", "infonce_l2_raw", "infonce_cos", "hinge"]


def features(seed: int, b: int = 12, d: int = 6, scale: float = 1.0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(b, d, generator=gen, dtype=torch.float64) * scale


@pytest.mark.parametrize("name", REGULARIZERS)
class TestRegularizerContract:
    @settings(deadline=None, max_examples=20)
    @given(seed=st.integers(0, 2**31 - 1))
    def test_permutation_invariance(self, name, seed):
        h = features(seed)
        loss = REGULARIZERS[name]()
        perm = torch.randperm(h.shape[0], generator=torch.Generator().manual_seed(seed))
        torch.testing.assert_close(loss(h), loss(h[perm]))

    def test_flattens_per_sample(self, name):
        h = features(1, b=8, d=12)
        loss = REGULARIZERS[name]()
        torch.testing.assert_close(loss(h.view(8, 3, 4)), loss(h))

    def test_batch_of_one_is_an_error(self, name):
        with pytest.raises(ValueError, match="at least 2"):
            REGULARIZERS[name]()(torch.randn(1, 4))

    def test_gradient_matches_finite_differences(self, name):
        h = features(2, b=6, d=4).requires_grad_()
        torch.autograd.gradcheck(REGULARIZERS[name](), (h,))

    def test_spreading_lowers_the_loss(self, name):
        h = features(3, scale=0.05)
        loss = REGULARIZERS[name]()
        if name == "infonce_cos":  # scale does not matter; spread directions instead
            narrow = torch.ones(12, 6, dtype=torch.float64) + 0.05 * h
            assert loss(h) < loss(narrow)
        else:
            assert loss(h * 20) < loss(h)


@pytest.mark.parametrize("name", ["infonce_l2", "infonce_l2_raw", "infonce_cos", "covariance"])
def test_no_clamping_distant_pairs_still_get_gradient(name):
    """Unlike the reference code's clamp to [-10, 10]; a hinge has no gradient past its margin by design."""
    h = features(4, scale=10.0).requires_grad_()
    REGULARIZERS[name]()(h).backward()
    assert h.grad.abs().sum() > 0 and torch.isfinite(h.grad).all()


@pytest.mark.parametrize("name", TRANSLATION_INVARIANT)
def test_translation_invariance(name):
    h = features(5)
    loss = REGULARIZERS[name]()
    torch.testing.assert_close(loss(h), loss(h + torch.randn(1, 6, dtype=torch.float64) * 3))


def test_cosine_scale_invariance():
    h = features(6)
    scales = torch.rand(12, 1, dtype=torch.float64) * 10 + 0.1
    torch.testing.assert_close(InfoNCECosine()(h), InfoNCECosine()(h * scales))


@pytest.mark.parametrize("name", COLLAPSE_IS_MAXIMUM)
@settings(deadline=None, max_examples=20)
@given(seed=st.integers(0, 2**31 - 1))
def test_collapsed_batch_is_the_worst_case(name, seed):
    loss = REGULARIZERS[name]()
    h = features(seed)
    collapsed = h[:1].expand(12, 6)
    assert loss(collapsed) >= loss(h) - 1e-12


def test_normalized_infonce_l2_is_scale_invariant_and_bounded():
    """Scaling the features up lowers the raw form without bound, not the normalised one; the normalised
    one reaches its lower bound -2B / ((B - 1) tau) exactly for an equidistant batch (a simplex)."""
    h = features(3)
    raw, normalized = InfoNCEL2(0.5, normalize=False), InfoNCEL2(0.5)
    torch.testing.assert_close(normalized(h), normalized(h * 37.0))
    assert raw(h * 37.0) < raw(h) - 100
    b, tau = 6, 0.5
    simplex = torch.eye(b, dtype=torch.float64)  # every pair at the same distance
    bound = torch.tensor(-2 * b / ((b - 1) * tau), dtype=torch.float64)
    torch.testing.assert_close(InfoNCEL2(tau)(simplex), bound)
    assert normalized(h) > bound


def test_collapsed_values():
    collapsed = torch.ones(8, 5, dtype=torch.float64)
    assert InfoNCEL2(0.5)(collapsed) == 0.0
    assert InfoNCEL2(0.5, normalize=False)(collapsed) == 0.0
    torch.testing.assert_close(InfoNCECosine(0.5)(collapsed), torch.tensor(2.0, dtype=torch.float64))
    torch.testing.assert_close(Hinge(margin=2.0, eps=0.0)(collapsed), torch.tensor(2.0, dtype=torch.float64))
    torch.testing.assert_close(
        Covariance(lambda_var=0.5, sigma_min=1.0)(collapsed), torch.tensor(0.5, dtype=torch.float64)
    )


def test_covariance_collapse_is_worst_among_decorrelated_batches():
    """For the covariance form the variance floor makes collapse worst among whitened batches."""
    h = features(7, b=64, d=4)
    h = h - h.mean(0)
    whitened = h @ torch.linalg.inv(torch.linalg.cholesky(h.T @ h / 63)).T * 0.5
    loss = Covariance()
    assert loss(torch.zeros(64, 4, dtype=torch.float64)) > loss(whitened)


def test_hinge_is_zero_when_all_pairs_beyond_margin():
    h = torch.eye(6, dtype=torch.float64) * 10
    assert Hinge(margin=1.0)(h) == 0.0


def test_invalid_hyperparameters():
    for make in (
        lambda: InfoNCEL2(0),
        lambda: InfoNCECosine(-1),
        lambda: Hinge(0),
        lambda: Covariance(sigma_min=0),
    ):
        with pytest.raises(ValueError):
            make()


def _reference_infonce_l2(h: torch.Tensor, tau: float, normalize: bool) -> torch.Tensor:
    """The formula of docs/conventions.md written the plain way (cdist, explicit off-diagonal mask)."""
    h = h.reshape(h.shape[0], -1).double()
    b, d = h.shape
    dist = torch.cdist(h, h).pow(2) / d
    if normalize:
        dist = dist / (h - h.mean(0)).pow(2).mean()
    off = ~torch.eye(b, dtype=torch.bool)
    return torch.logsumexp(-dist[off] / tau, 0) - math.log(b * (b - 1))


@settings(deadline=None, max_examples=25)
@given(
    seed=st.integers(0, 2**31 - 1),
    batch=st.integers(2, 24),
    dims=st.lists(st.integers(1, 12), min_size=1, max_size=4),
    normalize=st.booleans(),
)
def test_fused_infonce_l2_equals_the_plain_formula_per_layer(seed, batch, dims, normalize):
    """InfoNCE-L2 over several layers at once (padded, one batched matmul) gives each layer's value of
    the plain formula; so does the one-layer call."""
    torch.manual_seed(seed)
    loss = InfoNCEL2(0.5, normalize=normalize, eps=0.0)
    features = [torch.randn(batch, d) * (1 + i) + i for i, d in enumerate(dims)]
    expected = torch.stack([_reference_infonce_l2(f, 0.5, normalize) for f in features]).float()
    torch.testing.assert_close(loss.dispersion_many(features), expected, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(loss(features[0]), expected[0], rtol=1e-4, atol=1e-4)


def test_fused_gradient_equals_per_layer_gradient():
    torch.manual_seed(0)
    loss = InfoNCEL2(0.5)
    features = [torch.randn(16, d, requires_grad=True) for d in (3, 8, 5)]
    loss.dispersion_many(features).sum().backward()
    fused = [f.grad.clone() for f in features]
    for f in features:
        f.grad = None
        _reference_infonce_l2(f, 0.5, True).float().backward()
        torch.testing.assert_close(f.grad, fused.pop(0), rtol=1e-4, atol=1e-6)
