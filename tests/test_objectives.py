"""Flow objectives: shared contract (keys, reduction, mask, gradient) and analytic identities."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from analytic_flows import gaussian_batch
from dm1.losses import OBJECTIVES as REGISTERED
from dm1.losses import (
    Dispersion,
    InfoNCEL2,
    LogitNormal,
    MeanFlowLoss,
    ReFlowLoss,
    ShortCutLoss,
    meanflow_target,
    sample_interval,
    shortcut_target,
)
from dm1.nn import FlowVelocityNet, MLPObsEncoder

#: every registered objective (``dm1.losses.OBJECTIVES``: a new one is under these tests once registered)
#: and MeanFlow's other two ways to its JVP
OBJECTIVES = {
    **REGISTERED,
    "meanflow_fused": lambda net, **kw: MeanFlowLoss(net, jvp="fused", **kw),
    "meanflow_autograd": lambda net, **kw: MeanFlowLoss(net, jvp="autograd", **kw),
}


def small_net(horizon=4, action_dim=2, obs_dim=3):
    return FlowVelocityNet(
        (horizon, action_dim), MLPObsEncoder(obs_dim, hidden=16, out_dim=8), width=32, depth=1
    )


def batch(b=16, horizon=4, action_dim=2, obs_dim=3):
    return TensorDict(
        {"observation": torch.randn(b, 1, obs_dim), "action": torch.rand(b, horizon, action_dim) * 2 - 1}, [b]
    )


@pytest.mark.parametrize("name", OBJECTIVES)
class TestObjectiveContract:
    def test_outputs_and_gradient(self, name):
        net = small_net()
        loss = OBJECTIVES[name](net)
        out = loss(batch())
        main = f"loss_{loss.loss_name}"
        assert set(loss.out_keys) == {main}
        assert out[main].ndim == 0 and torch.isfinite(out[main])
        assert all(not v.requires_grad for k, v in out.items() if not k.startswith("loss"))
        out[main].backward()
        grads = [p.grad for p in net.parameters()]
        assert all(g is not None for g in grads) and sum(g.abs().sum() for g in grads) > 0

    def test_reduction(self, name):
        torch.manual_seed(3)
        per = OBJECTIVES[name](small_net(), reduction="none")
        td = batch()
        torch.manual_seed(1)
        none = per(td)[f"loss_{per.loss_name}"]
        per.reduction = "mean"
        torch.manual_seed(1)
        mean = per(td)[f"loss_{per.loss_name}"]
        assert none.shape == (16,)
        torch.testing.assert_close(none.mean(), mean)
        with pytest.raises(ValueError, match="reduction"):
            OBJECTIVES[name](small_net(), reduction="max")

    def test_set_keys(self, name):
        net = small_net()
        loss = OBJECTIVES[name](net)
        td = batch().rename_key_("action", "expert_action")
        with pytest.raises(KeyError, match="action"):
            loss(td)
        loss.set_keys(action="expert_action")
        assert "expert_action" in loss.in_keys
        assert torch.isfinite(loss(td)[loss.out_keys[0]])
        with pytest.raises(ValueError, match="not an accepted"):
            loss.set_keys(bogus="x")
        with pytest.raises(KeyError, match="does not read"):
            loss.set_keys(time="tau")

    def test_padding_mask_excludes_padded_steps(self, name):
        """Two networks that differ only at padded steps give the same loss once those are masked (and
        different losses unmasked), whatever the objective's target; a mask of another length is refused."""
        net, td = gaussian_batch(4, 32, action_shape=(4, 2), sigma=0.0)
        loss = OBJECTIVES[name](net, action_bounds=None)

        def value(offset_at_padded: float) -> torch.Tensor:
            net.offset = torch.zeros(4, 2, dtype=torch.float64)
            net.offset[2:] = offset_at_padded
            torch.manual_seed(0)
            return loss(td)[loss.out_keys[0]]

        assert abs(value(0.3) - value(0.0)) > 1e-3
        mask = torch.ones(32, 4, dtype=torch.bool)
        mask[:, 2:] = False
        td["action_mask"] = mask
        torch.testing.assert_close(value(0.3), value(0.0))
        td["action_mask"] = torch.ones(32, 3, dtype=torch.bool)
        with pytest.raises(ValueError, match="action_mask"):
            loss(td)

    def test_observation_draws_equal_repeated_observations_with_one_encoder_pass(self, name):
        """K draws per observation: the same losses and gradients as the batch with every observation
        repeated K times (the same random draws), the encoder run on the B observations only, and a
        dispersion on the condition that sees each observation once and reaches the encoder."""
        net, td, draws = small_net(), batch(b=8), 3
        main = OBJECTIVES[name](net).out_keys[0]
        rows = []
        net.cond_embed.register_forward_hook(  # the passes that carry gradient (not the targets' no-grad ones)
            lambda module, args, out: rows.append(out.shape[0]) if torch.is_grad_enabled() else None
        )
        results, encoded = [], []
        for k, data in ((draws, td), (1, td.repeat_interleave(draws, 0))):
            net.zero_grad()
            rows.clear()
            torch.manual_seed(2)
            out = OBJECTIVES[name](net, observation_draws=k)(data)
            out[main].backward()
            results.append((out[main].detach(), [p.grad.clone() for p in net.parameters()]))
            encoded.append(list(rows))
        assert encoded == [[8], [24]]
        torch.testing.assert_close(results[0][0], results[1][0])
        for grad, expected in zip(results[0][1], results[1][1], strict=True):
            torch.testing.assert_close(grad, expected, rtol=1e-4, atol=1e-6)
        net.zero_grad()
        rows.clear()
        disp = Dispersion(net, ["cond_embed"], InfoNCEL2(0.5), weight=1.0)
        OBJECTIVES[name](net, dispersion=disp, observation_draws=draws)(td)["loss_dispersive"].backward()
        assert rows == [8] and net.cond_embed.mlp[0].weight.grad.abs().sum() > 0
        td["given_noise"] = torch.randn(8, 4, 2)
        with pytest.raises(ValueError, match="given draws"):
            OBJECTIVES[name](net, observation_draws=2)(td)
        with pytest.raises(ValueError, match="observation_draws"):
            OBJECTIVES[name](net, observation_draws=0)

    def test_dispersion_terms(self, name):
        net = small_net()
        disp = Dispersion(net, ["time_embed", "cond_embed"], InfoNCEL2(0.5), weight=0.5)
        out = OBJECTIVES[name](net, dispersion=disp)(batch())
        assert {"loss_dispersive", "dispersive_time_embed", "dispersive_cond_embed"} <= set(out.keys())
        torch.testing.assert_close(
            out["loss_dispersive"], 0.5 * (out["dispersive_time_embed"] + out["dispersive_cond_embed"])
        )


def test_bad_inputs_name_the_key():
    loss = MeanFlowLoss(small_net())
    with pytest.raises(ValueError, match="'action'"):
        loss(TensorDict({"observation": torch.randn(4, 1, 3), "action": torch.randn(4)}, [4]))
    with pytest.raises(ValueError, match="flow_ratio"):
        MeanFlowLoss(small_net(), flow_ratio=1.5)
    with pytest.raises(ValueError, match="jvp"):
        MeanFlowLoss(small_net(), jvp="reverse")
    with pytest.raises(ValueError, match="power of two"):
        ShortCutLoss(small_net(), max_steps=100)


# -- analytic identities ------------------------------------------------------------------------


def _exact_velocity(net, obs):
    mu = net.mean(obs)
    return lambda x, r, t: net.exact(x, r, t, mu)


@settings(deadline=None, max_examples=25)
@given(seed=st.integers(0, 2**31 - 1), sigma=st.sampled_from([0.0, 0.3, 1.0, 2.0]))
def test_meanflow_identity_holds_for_exact_average_velocity(seed, sigma):
    """With the exact u and the marginal velocity v(x, t) = u(x, t, t), the JVP target equals u."""
    net, td = gaussian_batch(seed, 32, sigma=sigma)
    gen = torch.Generator().manual_seed(seed)
    t = torch.rand(32, generator=gen, dtype=torch.float64) * 0.98 + 0.01
    r = t * torch.rand(32, generator=gen, dtype=torch.float64)
    x = torch.randn(32, 3, 2, generator=gen, dtype=torch.float64) * 2
    u_fn = _exact_velocity(net, td["observation"])
    u, target = meanflow_target(u_fn, x, r, t, u_fn(x, t, t))
    torch.testing.assert_close(target, u, rtol=1e-8, atol=1e-8)


def test_meanflow_identity_fails_with_the_swapped_tangent():
    """The trap from the MeanFlow reference notes: tangent (v, 1, 0) for (x, r, t) is wrong."""
    net, td = gaussian_batch(0, 32, sigma=1.0)
    u_fn = _exact_velocity(net, td["observation"])
    t = torch.full((32,), 0.8, dtype=torch.float64)
    r = torch.full((32,), 0.2, dtype=torch.float64)
    x = torch.randn(32, 3, 2, dtype=torch.float64)
    swapped = lambda x_, t_, r_: u_fn(x_, r_, t_)  # noqa: E731 - differentiates w.r.t. r instead of t
    u, target = meanflow_target(swapped, x, t, r, u_fn(x, t, t))
    assert (target - u).abs().max() > 1e-2


@pytest.mark.parametrize("jvp", ["split", "fused"])
@settings(deadline=None, max_examples=10)
@given(seed=st.integers(0, 2**31 - 1))
def test_meanflow_loss_is_zero_on_dirac_data_and_positive_when_perturbed(jvp, seed):
    net, td = gaussian_batch(seed, 64, sigma=0.0)
    torch.manual_seed(seed)
    out = MeanFlowLoss(net, jvp=jvp, action_bounds=None)(td)
    assert out["loss_meanflow"] < 1e-10
    net.offset = 0.1
    out = MeanFlowLoss(net, jvp=jvp, action_bounds=None)(td)
    torch.testing.assert_close(out["loss_meanflow"], torch.tensor(0.01, dtype=torch.float64))


def test_reflow_loss_zero_on_dirac_data():
    net, td = gaussian_batch(1, 64, sigma=0.0)
    assert ReFlowLoss(net, action_bounds=None)(td)["loss_reflow"] < 1e-10
    net.offset = 0.2
    assert ReFlowLoss(net, action_bounds=None)(td)["loss_reflow"] > 0.03


@settings(deadline=None, max_examples=15)
@given(seed=st.integers(0, 2**31 - 1), sigma=st.sampled_from([0.3, 1.0]), level=st.integers(0, 6))
def test_shortcut_self_consistency_exact_for_exact_velocity(seed, sigma, level):
    net, td = gaussian_batch(seed, 16, sigma=sigma)
    u_fn = _exact_velocity(net, td["observation"])
    d = torch.full((16,), 2.0**-level, dtype=torch.float64)
    t = torch.ones(16, dtype=torch.float64) * d * torch.randint(1, 2**level + 1, (16,)).double()
    x = torch.randn(16, 3, 2, dtype=torch.float64)
    torch.testing.assert_close(shortcut_target(u_fn, x, t, d), u_fn(x, t - d, t))


def test_shortcut_loss_zero_on_dirac_data():
    net, td = gaussian_batch(2, 64, sigma=0.0)
    out = ShortCutLoss(net, action_bounds=None)(td)
    assert out["loss_shortcut"] < 1e-10
    assert out["mse_bootstrap"] < 1e-10 and out["mse_flow"] < 1e-10


def test_split_and_fused_meanflow_agree():
    """Same loss, same gradients, dispersion features included."""
    net = small_net().double()
    td = batch().double()
    grads, losses = [], []
    for mode in ("split", "fused"):
        net.zero_grad()
        disp = Dispersion(net, ["time_embed", "interval_embed", "cond_embed"], InfoNCEL2(0.5), 0.5)
        torch.manual_seed(7)
        out = MeanFlowLoss(net, jvp=mode, dispersion=disp)(td)
        (out["loss_meanflow"] + out["loss_dispersive"]).backward()
        disp.remove()
        losses.append(torch.stack([out["loss_meanflow"], out["loss_dispersive"]]))
        grads.append(torch.cat([p.grad.flatten() for p in net.parameters()]))
    torch.testing.assert_close(losses[0], losses[1])
    torch.testing.assert_close(grads[0], grads[1])


def test_split_mode_rejects_stochastic_networks_without_hand_written_jvps():
    net = small_net()
    net.trunk.blocks[0].body.insert(1, torch.nn.Dropout(0.5))  # no JVP rule: torch.func.jvp, second pass
    assert net.time_derivative_gaps == ["trunk.blocks.0.body.1 (Dropout)"]
    with pytest.raises(ValueError, match=r"trunk\.blocks\.0\.body\.1 \(Dropout\)"):
        MeanFlowLoss(net)  # split mode: refused by name at construction
    with pytest.raises(RuntimeError, match="fused"):
        MeanFlowLoss(net, jvp="autograd")(batch())
    assert torch.isfinite(MeanFlowLoss(net, jvp="fused")(batch())["loss_meanflow"])
    encoder_dropout = small_net()  # outside the trunk: the hand-written JVP reuses the one forward pass,
    encoder_dropout.cond_embed.mlp.insert(1, torch.nn.Dropout(0.5))  # so split mode is exact, as fused
    assert encoder_dropout.has_time_derivative
    td, losses = batch(), []
    for mode in ("split", "fused"):
        torch.manual_seed(11)  # same (r, t), noise and dropout mask in both modes
        losses.append(MeanFlowLoss(encoder_dropout, jvp=mode)(td)["loss_meanflow"])
    torch.testing.assert_close(*losses)


def test_meanflow_time_pairs_and_flow_ratio():
    loss = MeanFlowLoss(small_net(), flow_ratio=0.25)
    out = loss(batch(b=64))
    assert out["frac_r_eq_t"] == 0.25


def test_sample_interval_puts_the_r_equal_t_rows_first():
    r, t = sample_interval(LogitNormal(), 64, 0.25, generator=torch.Generator().manual_seed(0))
    assert torch.equal(r[:16], t[:16]) and bool((r[16:] < t[16:]).all())
    assert bool((r > 0).all() and (t < 1).all())


def test_meanflow_target_is_the_same_for_scattered_and_contiguous_r_below_t_rows():
    """The contiguous block (a slice, the default draws) and scattered rows (an index, given draws) give
    the same per-sample losses, row for row."""
    torch.manual_seed(0)
    net, td = small_net(), batch(b=12)
    r, t = sample_interval(LogitNormal(), 12, 0.5)
    td.update({"given_noise": torch.randn(12, 4, 2), "given_t": t, "given_r": r})
    perm = torch.randperm(12)
    losses = [MeanFlowLoss(net, reduction="none")(x)["loss_meanflow"] for x in (td, td[perm])]
    torch.testing.assert_close(losses[0][perm], losses[1], rtol=1e-5, atol=1e-7)


def test_adaptive_weight_changes_the_loss_but_not_the_target():
    td = batch()
    torch.manual_seed(0)
    plain = MeanFlowLoss(small_net())(td)
    torch.manual_seed(0)
    adaptive = MeanFlowLoss(small_net(), adaptive_p=1.0)(td)
    torch.testing.assert_close(plain["mse"], adaptive["mse"])
    assert not torch.allclose(plain["loss_meanflow"], adaptive["loss_meanflow"])


def test_each_objective_names_its_sampler_and_options():
    from dm1.losses import OBJECTIVES, objective_options
    from dm1.samplers import SAMPLERS, DDPMSampler, EulerSampler, MeanFlowSampler, ShortCutSampler

    expected = {
        "meanflow": MeanFlowSampler,
        "shortcut": ShortCutSampler,
        "reflow": EulerSampler,
        "ddpm": DDPMSampler,
    }
    named = {m: SAMPLERS.get(cls.default_sampler) for m, cls in OBJECTIVES.items()}
    assert None not in named.values(), named  # a registered objective names a registered sampler
    assert expected.items() <= named.items()
    assert objective_options("meanflow")["adaptive_p"] == 0.0 and "jvp" in objective_options("meanflow")
    assert "dispersion" not in objective_options("shortcut") and "bootstrap_fraction" in objective_options(
        "shortcut"
    )
    assert objective_options("ddpm")["diffusion_steps"] == 100
    with pytest.raises(ValueError, match="unknown objective 'mf' \\(now 'meanflow'\\)"):
        objective_options("mf")


def test_an_objective_is_named_as_its_loss_and_old_names_map_to_it():
    """One name per objective: ``OBJECTIVES[name]`` logs ``loss_<name>``; the names checkpoints stored
    before the rename map onto registered ones."""
    from dm1.losses import OBJECTIVES, RENAMED_OBJECTIVES
    from dm1.train.inference_checkpoint import recipe_fields_now

    assert all(cls.loss_name == name for name, cls in OBJECTIVES.items())
    assert set(RENAMED_OBJECTIVES.values()) <= set(OBJECTIVES)
    assert recipe_fields_now({"method": "mf", "vit_embed": 64})["objective"] == "meanflow"
    assert recipe_fields_now({"objective": "ddpm"})["objective"] == "ddpm"


def test_time_samplers_named_as_recipes_store_them():
    from dm1.losses import Uniform, as_time_sampler

    sampler = MeanFlowLoss(small_net(), time_sampler="logit_normal:0.5,2.0").time_sampler
    assert isinstance(sampler, LogitNormal) and (sampler.mean, sampler.std) == (0.5, 2.0)
    assert isinstance(ReFlowLoss(small_net(), time_sampler="uniform").time_sampler, Uniform)
    assert as_time_sampler(None, Uniform()).__class__ is Uniform
    for bad in ("logit_normal", "logit_normal:1", "logit_normal:0,-1", "beta:1,1", "uniform:0", 3.0):
        with pytest.raises(ValueError, match="time_sampler must be"):
            MeanFlowLoss(small_net(), time_sampler=bad)


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda net: MeanFlowLoss(net, adaptive_p=float("nan")), ValueError, "adaptive_p must be finite"),
        (lambda net: MeanFlowLoss(net, adaptive_c=0.0), ValueError, "adaptive_c must be finite and > 0"),
        (lambda net: MeanFlowLoss(net, flow_ratio=float("nan")), ValueError, "flow_ratio must be in"),
        (lambda net: LogitNormal(float("nan"), 1.0), ValueError, "mean must be a finite real number"),
        (lambda net: LogitNormal(0.0, "1"), TypeError, "std must be a real number, got str"),
    ],
)
def test_objective_hyperparameters_fail_at_construction(make, error, match):
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1)
    with pytest.raises(error, match=match):
        make(net)


@pytest.mark.parametrize("name", sorted(OBJECTIVES))
def test_a_float_mask_and_a_float64_batch_are_refused_naming_the_key(name):
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1)
    loss = OBJECTIVES[name](net)
    good = TensorDict({"observation": torch.randn(8, 1, 3), "action": torch.rand(8, 4, 2) * 2 - 1}, [8])
    float_mask = good.clone().set("action_mask", torch.ones(8, 4))
    with pytest.raises(TypeError, match=r"action_mask 'action_mask' must be bool .* got torch.float32"):
        loss(float_mask)
    for key in ("observation", "action"):
        wide = good.clone().set(key, good[key].double())
        with pytest.raises(TypeError, match=rf"'{key}' is torch.float64 but velocity_net's parameters"):
            loss(wide)
    assert torch.isfinite(
        loss(good.set("action_mask", torch.ones(8, 4, dtype=torch.bool)))[f"loss_{loss.loss_name}"]
    )
