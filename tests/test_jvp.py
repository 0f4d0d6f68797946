"""Hand-written JVPs (``dm1.nn.jvp``) equal ``torch.func.jvp``; MeanFlow uses them and falls back cleanly."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torch import nn
from torch.func import jvp

from dm1.losses import MeanFlowLoss
from dm1.nn import FlowVelocityNet, MLPObsEncoder, ResidualMLP, TimeEmbedding
from dm1.nn.jvp import record_primal, supports_tangent, tangent

#: dm1's default network, and DM1's (``(t, r)`` with time MLPs, Mish residual trunk without norms)
NET_CONFIGS = {
    "default": {},
    "dm1": {
        "interval": "start",
        "time_dim": 16,
        "time_hidden": 32,
        "activation": "mish",
        "layer_norm": False,
    },
    "silu_embeddings": {"time_activation": "silu"},
}


def _net(depth=2, config="default"):
    encoder = MLPObsEncoder(5, hidden=16, out_dim=8)
    return FlowVelocityNet((4, 3), encoder, width=32, depth=depth, **NET_CONFIGS[config]).double()


def _inputs(seed, b=12):
    g = torch.Generator().manual_seed(seed)
    t = torch.rand(b, generator=g, dtype=torch.float64)
    td = TensorDict(
        {
            "x_t": torch.randn(b, 4, 3, generator=g, dtype=torch.float64),
            "r": t * torch.rand(b, generator=g, dtype=torch.float64),
            "t": t,
            "observation": torch.randn(b, 1, 5, generator=g, dtype=torch.float64),
        },
        [b],
    )
    return td, torch.randn(b, 4, 3, generator=g, dtype=torch.float64)


def _batch(b=16):
    return TensorDict(
        {
            "observation": torch.randn(b, 1, 5, dtype=torch.float64),
            "action": torch.rand(b, 4, 3, dtype=torch.float64) * 2 - 1,
        },
        [b],
    )


@settings(deadline=None, max_examples=20)
@given(seed=st.integers(0, 2**31 - 1), depth=st.integers(0, 3), config=st.sampled_from(sorted(NET_CONFIGS)))
def test_velocity_net_time_derivative_equals_forward_mode_ad(seed, depth, config):
    torch.manual_seed(seed)
    net = _net(depth, config)
    assert net.has_time_derivative
    for p in net.parameters():  # non-trivial biases and scales everywhere
        nn.init.normal_(p, std=0.5)
    td, v = _inputs(seed)

    def velocity(x, r, t):
        return net(td.copy().update({"x_t": x, "r": r, "t": t}))["velocity"]

    tangents = (v, torch.zeros_like(td["r"]), torch.ones_like(td["t"]))
    _, dudt_ref = jvp(velocity, (td["x_t"], td["r"], td["t"]), tangents)
    with net.record_primal() as inputs:
        net(td.copy())
    torch.testing.assert_close(net.time_derivative(inputs, v), dudt_ref, rtol=1e-9, atol=1e-11)
    rows = torch.tensor([0, 3, 4, 11])
    torch.testing.assert_close(
        net.time_derivative(inputs, v[rows], rows), dudt_ref[rows], rtol=1e-9, atol=1e-11
    )
    block = slice(5, 9)  # the contiguous r < t block MeanFlow reads as a view
    torch.testing.assert_close(
        net.time_derivative(inputs, v[block], block), dudt_ref[block], rtol=1e-9, atol=1e-11
    )


@pytest.mark.parametrize(
    "module, shape",
    [
        (TimeEmbedding(8, 16), (7,)),
        (TimeEmbedding(8), (7,)),
        (ResidualMLP(6, 5, width=16, depth=2), (7, 6)),
        (ResidualMLP(6, 5, width=16, depth=2, activation="mish", layer_norm=False), (7, 6)),
        (nn.Sequential(nn.Linear(6, 4, bias=False), nn.Mish()), (7, 6)),
        (nn.Sequential(nn.LayerNorm(6), nn.SiLU()), (7, 6)),
        (nn.LayerNorm([2, 3]), (7, 2, 3)),
        (nn.LayerNorm(6, elementwise_affine=False), (7, 6)),
    ],
    ids=[
        "time_embedding_mlp",
        "time_embedding_sinusoids",
        "residual_mlp_preln_silu",
        "residual_mlp_mish",
        "sequential_no_bias",
        "layer_norm_silu",
        "layer_norm_2d",
        "layer_norm_no_affine",
    ],
)
def test_module_tangent_equals_forward_mode_ad(module, shape):
    module = module.double()
    for p in module.parameters():  # LayerNorm's unit weights and zero biases would hide a missing factor
        nn.init.normal_(p, std=0.7)
    x, dx = torch.randn(*shape, dtype=torch.float64), torch.randn(*shape, dtype=torch.float64)
    y_ref, dy_ref = jvp(module, (x,), (dx,))
    with record_primal(module) as inputs:
        y = module(x)
    torch.testing.assert_close(y, y_ref)
    torch.testing.assert_close(tangent(module, dx, inputs), dy_ref)


def test_recording_errors():
    mish = nn.Mish()
    twice = nn.Sequential(mish, mish)
    with pytest.raises(RuntimeError, match="Mish ran twice"), record_primal(twice):
        twice(torch.randn(2, 3))
    with pytest.raises(RuntimeError, match="no recorded input for Mish"):
        tangent(mish, torch.randn(2, 3), {})
    assert not mish._forward_pre_hooks  # the recording hooks are gone after the block
    relu = nn.Sequential(nn.Linear(3, 3), nn.ReLU())
    assert not supports_tangent(relu) and supports_tangent(ResidualMLP(3, 3, 8, 1))
    with pytest.raises(NotImplementedError, match="no hand-written JVP for ReLU"):
        tangent(relu, torch.randn(2, 3), {})


class _ScaledVelocityNet(FlowVelocityNet):
    def forward(self, tensordict):
        out = super().forward(tensordict)
        return out.set("velocity", out["velocity"] * (1 + out["t"].view(-1, 1, 1)))


def test_networks_the_rules_do_not_describe_have_no_hand_written_jvp():
    assert not supports_tangent(nn.Sequential(nn.Linear(3, 3), nn.Mish(inplace=True)))
    shared = nn.Mish()
    assert not supports_tangent(nn.Sequential(shared, nn.Linear(3, 3), shared))

    class TwiceLinear(nn.Linear):
        def forward(self, x):
            return 2 * super().forward(x)

    assert not supports_tangent(nn.Sequential(TwiceLinear(3, 3)))
    scaled = _ScaledVelocityNet((4, 3), MLPObsEncoder(5, hidden=16, out_dim=8), width=32, depth=1)
    assert not scaled.has_time_derivative
    net = _net(config="dm1")  # interval="start": interval_embed has zero tangent and is not recorded
    net.interval_embed[2] = net.time_embed[2]  # one Mish shared by the recorded and the unrecorded embedding
    assert not net.has_time_derivative
    shared = _net()  # interval="length": both embeddings are recorded, a shared one would be ambiguous
    shared.interval_embed = shared.time_embed
    assert not shared.has_time_derivative
    assert net.time_derivative_gaps == [
        "a nonlinear layer shared with the condition (or interval) embedding, whose tangent is 0"
    ]
    assert "shared" in " ".join(shared.time_derivative_gaps)
    assert scaled.time_derivative_gaps == ["_ScaledVelocityNet overrides forward or _condition"]
    td, losses = _batch(), []
    for mode in ("autograd", "fused"):  # MeanFlow still trains it, through torch.func.jvp
        torch.manual_seed(3)
        losses.append(MeanFlowLoss(net, jvp=mode)(td)["loss_meanflow"])
    torch.testing.assert_close(*losses)


def test_a_layer_without_a_jvp_rule_is_refused_by_name_unless_the_slow_path_is_asked_for():
    """jvp='split' on a FlowVelocityNet promises the hand-written JVP: a trunk layer without a rule is a
    construction error naming it, not a silent second pass; jvp='autograd' takes that pass on request."""
    net = _net()
    assert net.has_time_derivative and net.time_derivative_gaps == []
    net.trunk.output[0] = nn.ReLU()  # the user's own activation: no rule
    net.time_embed[2] = nn.Mish(inplace=True)  # an in-place one would overwrite its recorded input
    assert not net.has_time_derivative
    assert net.time_derivative_gaps == ["time_embed.2 (Mish, in place)", "trunk.output.0 (ReLU)"]
    with pytest.raises(ValueError, match=r"no hand-written JVP for time_embed\.2 \(Mish, in place\); trunk"):
        MeanFlowLoss(net)
    torch.manual_seed(0)
    autograd = MeanFlowLoss(net, jvp="autograd")(_batch())["loss_meanflow"]
    torch.manual_seed(0)
    torch.testing.assert_close(autograd, MeanFlowLoss(net, jvp="fused")(_batch())["loss_meanflow"])


def test_meanflow_split_uses_the_hand_written_jvp_on_the_r_below_t_rows(monkeypatch):
    net = _net()
    rows = []
    original = FlowVelocityNet.time_derivative

    def counting(self, inputs, dx_t, idx=None):
        rows.append(dx_t.shape[0])
        return original(self, inputs, dx_t, idx)

    monkeypatch.setattr(FlowVelocityNet, "time_derivative", counting)
    out = MeanFlowLoss(net, flow_ratio=0.25)(_batch())
    assert rows == [12] and out["frac_r_eq_t"] == 0.25
