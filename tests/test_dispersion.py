"""Dispersion hooks: layer names, capture hygiene, and gradient on the hooked parameters."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from dm1.losses import (
    Covariance,
    Dispersion,
    InfoNCECosine,
    InfoNCEL2,
    MeanFlowLoss,
    ReFlowLoss,
    ShortCutLoss,
)
from dm1.nn import FlowVelocityNet, MLPObsEncoder

LAYERS = ["time_embed", "interval_embed", "cond_embed"]


def small_net():
    return FlowVelocityNet((4, 2), MLPObsEncoder(3, hidden=16, out_dim=8), width=32, depth=1).double()


def batch(b=16):
    return TensorDict(
        {
            "observation": torch.randn(b, 1, 3, dtype=torch.float64),
            "action": torch.rand(b, 4, 2, dtype=torch.float64) * 2 - 1,
        },
        [b],
    )


class UserPolicy(nn.Module):
    """Someone else's network: dispersion must hook it by dotted name."""

    def __init__(self):
        super().__init__()
        self.backbone = nn.Sequential(nn.Linear(3, 16), nn.Tanh(), nn.Linear(16, 8))
        self.head = nn.Linear(8, 1)

    def forward(self, x):
        return self.head(self.backbone(x))


def test_unknown_layer_suggests_the_closest_names():
    with pytest.raises(KeyError, match=r"'bakcbone\.2' \(did you mean 'backbone\.2'"):
        Dispersion(UserPolicy(), ["bakcbone.2"])
    with pytest.raises(
        KeyError, match=r"'head\.weight' \(did you mean 'head'\?\).*top-level layers: backbone, head"
    ):
        Dispersion(UserPolicy(), ["head.weight"])


def test_unknown_layer_message_stays_short_on_a_large_net():
    deep = nn.Sequential(*[nn.Sequential(nn.Linear(4, 4), nn.Tanh()) for _ in range(200)])
    with pytest.raises(KeyError) as err:
        Dispersion(deep, ["500"])
    assert len(str(err.value)) < 400 and "188 more" in str(err.value)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"weight": float("nan")}, ValueError, r"weight must be finite and >= 0, got nan"),
        ({"weight": float("inf")}, ValueError, r"weight must be finite"),
        ({"weight": -0.1}, ValueError, r"weight must be finite and >= 0, got -0.1"),
        ({"weight": torch.tensor(0.5)}, TypeError, r"weight must be a real number, got Tensor"),
        ({"loss": InfoNCECosine}, TypeError, r"got the class InfoNCECosine; pass e.g. InfoNCECosine\(\)"),
        ({"loss": nn.MSELoss()}, TypeError, r"must be a DispersiveLoss .* got MSELoss"),
    ],
)
def test_bad_arguments_fail_at_construction_naming_the_argument(kwargs, error, match):
    with pytest.raises(error, match=match):
        Dispersion(UserPolicy(), ["backbone.2"], **kwargs)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: InfoNCEL2(float("nan")), "tau must be finite and > 0, got nan"),
        (lambda: InfoNCECosine(0.0), "tau must be finite and > 0, got 0.0"),
        (lambda: Covariance(sigma_min=float("inf")), "sigma_min must be finite"),
        (lambda: Covariance(lambda_var=-1.0), "lambda_var must be finite and >= 0"),
    ],
)
def test_regularizer_hyperparameters_are_checked(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_module_without_trainable_parameters_is_refused_at_construction():
    frozen = UserPolicy().requires_grad_(False)
    with pytest.raises(ValueError, match="UserPolicy has no trainable parameter"):
        Dispersion(frozen, ["backbone.2"])


def test_a_parameter_free_layer_downstream_of_trainable_ones_works():
    net = UserPolicy()
    disp = Dispersion(net, ["backbone.1"], InfoNCECosine(0.5), weight=1.0)  # the Tanh
    with disp.capture() as feats:
        net(torch.randn(10, 3))
    disp(feats)["loss_dispersive"].backward()
    assert net.backbone[0].weight.grad.abs().sum() > 0 and net.head.weight.grad is None


def test_hooks_a_users_own_module_and_trains_it():
    net = UserPolicy()
    disp = Dispersion(net, ["backbone.2"], InfoNCECosine(0.5), weight=1.0)
    with disp.capture() as feats:
        net(torch.randn(10, 3))
    disp(feats)["loss_dispersive"].backward()
    assert net.backbone[0].weight.grad.abs().sum() > 0
    assert net.head.weight.grad is None  # the regularizer only reaches layers up to the hooked one


def test_nothing_captured_outside_capture_or_under_no_grad():
    net = UserPolicy()
    disp = Dispersion(net, ["backbone"])
    net(torch.randn(4, 3))
    with disp.capture() as feats, torch.no_grad():
        net(torch.randn(4, 3))
    assert feats == {}
    with pytest.raises(RuntimeError, match="no output recorded"):
        disp(feats)


def test_no_activation_kept_after_a_step_and_hooks_removable():
    net = small_net()
    disp = Dispersion(net, LAYERS)
    loss = MeanFlowLoss(net, dispersion=disp)
    loss(batch())
    assert disp._store is None and not disp.capturing
    disp.remove()
    assert all(not m._forward_hooks for m in net.modules())


def test_nested_capture_is_an_error():
    disp = Dispersion(UserPolicy(), ["head"])
    with disp.capture(), pytest.raises(RuntimeError, match="nested"), disp.capture():
        pass


def _dispersive_value(loss, td, seed):
    torch.manual_seed(seed)
    return loss(td)["loss_dispersive"]


@pytest.mark.parametrize(
    ("objective", "layers"),
    [
        (lambda net, d: MeanFlowLoss(net, dispersion=d), LAYERS),
        (lambda net, d: MeanFlowLoss(net, dispersion=d, jvp="fused"), LAYERS),
        (lambda net, d: ShortCutLoss(net, dispersion=d), LAYERS),
        # ReFlow asks for r = t: the interval t - r is 0 for every sample, its embedding one point
        (lambda net, d: ReFlowLoss(net, dispersion=d), ["time_embed", "cond_embed"]),
    ],
    ids=["meanflow_split", "meanflow_fused", "shortcut", "reflow"],
)
@pytest.mark.parametrize("normalize", [True, False], ids=["normalized", "raw"])
def test_gradient_on_hooked_parameters_matches_finite_differences(objective, layers, normalize):
    """The regularizer's gradient reaches every hooked layer, through the objective's own pass."""
    net = small_net()
    disp = Dispersion(net, layers, InfoNCEL2(0.5, normalize=normalize), weight=0.5)
    loss = objective(net, disp)
    td = batch()
    _dispersive_value(loss, td, seed=11).backward()
    for layer in layers:
        param = dict(net.named_parameters())[f"{layer}.{'mlp.0' if layer == 'cond_embed' else '1'}.weight"]
        assert param.grad.abs().sum() > 0, layer
        idx = torch.argmax(param.grad.abs())
        eps = 1e-6
        flat = param.data.view(-1)  # nudge in place; evaluate with grad mode on (hooks record only then)
        flat[idx] += eps
        plus = _dispersive_value(loss, td, seed=11).item()
        flat[idx] -= 2 * eps
        minus = _dispersive_value(loss, td, seed=11).item()
        flat[idx] += eps
        numeric = torch.tensor((plus - minus) / (2 * eps), dtype=torch.float64)
        torch.testing.assert_close(param.grad.view(-1)[idx], numeric, rtol=1e-4, atol=1e-8)


class SharedEmbedding(nn.Module):
    def __init__(self):
        super().__init__()
        self.embed = nn.Linear(1, 4)

    def forward(self, t, r):
        return self.embed(t) + self.embed(r)


def test_layer_called_twice_contributes_the_mean():
    net = SharedEmbedding()
    disp = Dispersion(net, ["embed"], InfoNCEL2(0.5), weight=1.0)
    t, r = torch.rand(8, 1), torch.rand(8, 1)
    with disp.capture() as feats:
        net(t, r)
    assert len(feats["embed"]) == 2
    expected = (InfoNCEL2(0.5)(net.embed(t)) + InfoNCEL2(0.5)(net.embed(r))) / 2
    torch.testing.assert_close(disp(feats)["loss_dispersive"], expected)


@pytest.mark.parametrize(
    "objective",
    [
        lambda net, d: MeanFlowLoss(net, dispersion=d),
        lambda net, d: MeanFlowLoss(net, dispersion=d, jvp="fused"),
        lambda net, d: ShortCutLoss(net, dispersion=d),
        lambda net, d: ReFlowLoss(net, dispersion=d),
    ],
    ids=["meanflow_split", "meanflow_fused", "shortcut", "reflow"],
)
def test_several_dispersions_compose(objective):
    """Two regularizers on disjoint layers: their weighted sum, each putting gradient on its own layer."""
    net = small_net()
    l2 = Dispersion(net, ["cond_embed"], InfoNCEL2(0.5), weight=0.3)
    cov = Dispersion(net, ["time_embed"], Covariance(), weight=0.7)
    both = objective(net, [l2, cov])
    torch.manual_seed(3)
    out = both(batch())
    assert {"dispersive_cond_embed", "dispersive_time_embed", "loss_dispersive"} <= set(out.keys())
    expected = 0.3 * out["dispersive_cond_embed"] + 0.7 * out["dispersive_time_embed"]
    torch.testing.assert_close(out["loss_dispersive"].detach(), expected)
    out["loss_dispersive"].backward()
    assert net.cond_embed.mlp[0].weight.grad.abs().sum() > 0
    assert net.time_embed[1].weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in net.trunk.parameters())  # downstream of every hooked layer


def test_dispersions_on_one_layer_are_refused():
    net = small_net()
    first, second = Dispersion(net, ["cond_embed"]), Dispersion(net, ["time_embed", "cond_embed"])
    with pytest.raises(ValueError, match="'cond_embed' is hooked by dispersion 0 and dispersion 1"):
        MeanFlowLoss(net, dispersion=[first, second])
    with pytest.raises(TypeError, match="InfoNCEL2"):
        MeanFlowLoss(net, dispersion=[InfoNCEL2()])


def test_max_rows_regularizes_a_strided_subsample_and_still_puts_gradient_on_the_layers():
    net = small_net()
    full = Dispersion(net, LAYERS, InfoNCEL2(0.5), weight=0.5)
    with full.capture() as features:
        MeanFlowLoss(net)(batch(b=32))
    sub = Dispersion(net, LAYERS, InfoNCEL2(0.5), weight=0.5, max_rows=8)
    strided = {name: [f[::4] for f in values] for name, values in features.items()}
    torch.testing.assert_close(sub(features)["loss_dispersive"], full(strided)["loss_dispersive"])
    # MeanFlow's r = t rows come first: the subsample keeps half of them, so t - r still varies
    assert sub._subsample(torch.arange(32.0)[:, None]).squeeze(1).tolist() == list(range(0, 32, 4))
    net.zero_grad()
    sub(features)["loss_dispersive"].backward()
    for layer in LAYERS:
        grads = [p.grad for p in dict(net.named_modules())[layer].parameters()]
        assert any(g is not None and g.abs().sum() > 0 for g in grads), layer
    with pytest.raises(ValueError, match="max_rows"):
        Dispersion(net, LAYERS, max_rows=1)
