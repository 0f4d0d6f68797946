"""Diffusion Policy as dm1 pieces: the DDPM schedule and objective, the DDPM/DDIM samplers (against
analytic noise predictors), the temporal U-Net, and their place in policies, specs and recipes."""

from __future__ import annotations

import json
import math
import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from dm1.losses import DDPMLoss, Dispersion, InfoNCEL2, MeanFlowLoss
from dm1.nn import (
    ConditionalUnet1D,
    FlatObsEncoder,
    FlowPolicy,
    FlowVelocityNet,
    MLPObsEncoder,
    PolicySpec,
    VelocityNetConfig,
    build_policy,
    build_velocity_net,
)
from dm1.paths import DiffusionSchedule
from dm1.samplers import SAMPLERS, DDIMSampler, DDPMSampler, MeanFlowSampler, replace_sampler
from dm1.train.ema import EMA


class GaussianNoiseOracle(TensorDictModuleBase):
    """The exact noise predictor ``E[eps | x_k]`` for actions ``a ~ N(mu, s^2)`` (per coordinate):
    ``sqrt(1 - abar) (x - sqrt(abar) mu) / (abar s^2 + 1 - abar)``; ``s = 0`` is a point mass."""

    def __init__(self, schedule: DiffusionSchedule, mu: float, s: float, shape=(4, 2)) -> None:
        super().__init__()
        self.schedule, self.mu, self.s, self.action_shape = schedule, mu, s, shape
        self.in_keys, self.out_keys = ["x_t", "r", "t", "observation"], ["velocity"]

    def forward(self, td):
        x, t = td["x_t"], td["t"]
        level = (t * self.schedule.diffusion_steps).round().long() - 1
        abar = self.schedule.signal(level).reshape(-1, 1, 1)
        eps = (1 - abar).sqrt() * (x - abar.sqrt() * self.mu) / (abar * self.s**2 + 1 - abar)
        td.set("velocity", eps)
        return td


def _obs(batch: int) -> TensorDict:
    return TensorDict({"observation": torch.zeros(batch, 1, 3)}, [batch])


def test_schedule_is_diffusion_policys_cosine_and_levels_start_from_pure_noise():
    schedule = DiffusionSchedule()
    abar = schedule.alphas_cumprod
    assert abar.shape == (100,) and bool((abar[1:] < abar[:-1]).all())
    assert 0.99 < abar[0] < 1.0 and abar[-1] < 1e-3  # little noise at k = 0, almost none left at k = 99
    assert schedule.sampling_levels(1) == [99]
    assert schedule.sampling_levels(10) == list(range(99, 0, -10))
    assert schedule.sampling_levels(100) == list(range(99, -1, -1))
    assert float(schedule.signal(torch.tensor(-1))) == 1.0
    assert torch.allclose(schedule.time_of(torch.tensor([0, 99])), torch.tensor([0.01, 1.0]))
    linear = DiffusionSchedule(1000, "linear").alphas_cumprod
    assert math.isclose(float(linear[0]), 1 - 1e-4, rel_tol=1e-6)
    for bad, match in [(0, "diffusion_steps"), (101, "nfe must be in"), ("cos", "beta_schedule")]:
        with pytest.raises(ValueError, match=match):
            if bad == "cos":
                DiffusionSchedule(100, bad)
            elif bad == 0:
                DiffusionSchedule(bad)
            else:
                schedule.sampling_levels(bad)


def test_ddpm_loss_is_zero_for_the_exact_noise_predictor_and_its_noising_matches_the_schedule():
    schedule = DiffusionSchedule()
    action = torch.full((64, 4, 2), 0.3)
    loss = DDPMLoss(GaussianNoiseOracle(schedule, 0.3, 0.0))
    out = loss(_obs(64).update({"action": action}))
    assert float(out["loss_ddpm"]) < 1e-8 and set(out.keys()) == {"loss_ddpm", "mse"}
    wrong = DDPMLoss(GaussianNoiseOracle(schedule, -0.3, 0.0))(_obs(64).update({"action": action}))
    assert float(wrong["loss_ddpm"]) > 1e-3
    # a given level (as its time) and noise give x_k = sqrt(abar) a + sqrt(1 - abar) eps
    eps, t = torch.randn(64, 4, 2), torch.full((64,), 0.5)
    seen = {}

    class Spy(GaussianNoiseOracle):
        def forward(self, td):
            seen.update(x=td["x_t"].clone(), t=td["t"].clone(), r=td["r"].clone())
            return super().forward(td)

    DDPMLoss(Spy(schedule, 0.3, 0.0))(_obs(64).update({"action": action, "given_noise": eps, "given_t": t}))
    abar = schedule.alphas_cumprod[49]
    assert torch.allclose(seen["x"], abar.sqrt() * action + (1 - abar).sqrt() * eps, atol=1e-6)
    assert torch.equal(seen["t"], seen["r"]) and torch.allclose(seen["t"], t)


@pytest.mark.parametrize("sampler", [DDPMSampler(100), DDPMSampler(20), DDIMSampler(10), DDIMSampler(1)])
def test_samplers_return_the_point_the_exact_predictor_was_built_for(sampler):
    oracle = GaussianNoiseOracle(sampler.schedule, 0.4, 0.0)
    out = sampler(_obs(16), oracle, action_shape=(4, 2), generator=torch.Generator().manual_seed(0))
    assert torch.allclose(out["action"], torch.full((16, 4, 2), 0.4), atol=1e-3)


@pytest.mark.parametrize("sampler", [DDPMSampler(100, None), DDIMSampler(50, None)])
def test_samplers_draw_the_gaussian_the_exact_predictor_was_built_for(sampler):
    """A wrong posterior variance or update would give another spread: the samples' mean and std are
    the data's, 0.2 and 0.5, within sampling error of 20 000 coordinates."""
    oracle = GaussianNoiseOracle(sampler.schedule, 0.2, 0.5, shape=(5, 1))
    action = sampler(_obs(4000), oracle, action_shape=(5, 1), generator=torch.Generator().manual_seed(1))[
        "action"
    ]
    assert abs(float(action.mean()) - 0.2) < 0.02 and abs(float(action.std()) - 0.5) < 0.02


def test_ddpm_is_stochastic_and_reproducible_with_a_generator_ddim_is_deterministic():
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1)
    noise = torch.randn(3, 4, 2)
    ddpm, ddim = FlowPolicy(net, DDPMSampler(10)), FlowPolicy(net, DDIMSampler(10))
    obs = torch.randn(3, 1, 3)
    first = ddpm.sample(obs, noise=noise)
    assert not torch.equal(first, ddpm.sample(obs, noise=noise))  # fresh noise inside the chain
    ddpm.generator = torch.Generator().manual_seed(3)
    again = ddpm.sample(obs, noise=noise)
    ddpm.generator = torch.Generator().manual_seed(3)
    assert torch.equal(again, ddpm.sample(obs, noise=noise))
    assert torch.equal(ddim.sample(obs, noise=noise), ddim.sample(obs, noise=noise))


def test_a_policy_switches_sampler_within_its_family_only():
    spec = PolicySpec(
        chunk_len=4,
        action_dim=2,
        obs_dim=3,
        sampler="ddpm",
        nfe=50,
        sampler_options={"diffusion_steps": 50, "beta_schedule": "linear"},
    )
    policy = build_policy(spec)
    assert isinstance(policy.sampler, DDPMSampler) and policy.sampler.schedule.diffusion_steps == 50
    with pytest.raises(ValueError, match=r"nfe must be in \[1, diffusion_steps=50\]"):
        policy.nfe = 51
    policy.use_sampler("ddim", 1)
    assert isinstance(policy.sampler, DDIMSampler) and policy.nfe == 1
    assert policy.sampler.schedule.beta_schedule == "linear"
    assert policy(TensorDict({"observation": torch.randn(2, 1, 3)}, [2]))["action"].shape == (2, 4, 2)
    with pytest.raises(
        ValueError, match=r"'meanflow' integrates a flow network.*choose from \['ddim', 'ddpm'\]"
    ):
        policy.use_sampler("meanflow")
    with pytest.raises(ValueError, match=r"\(a flow network\); choose from"):
        replace_sampler(MeanFlowSampler(1), "ddim")
    assert set(SAMPLERS) == {"meanflow", "shortcut", "euler", "ddpm", "ddim"}


def _unet(horizon: int = 8, obs_horizon: int = 2) -> ConditionalUnet1D:
    return ConditionalUnet1D(
        (horizon, 3),
        MLPObsEncoder(5, obs_horizon, 16, 8),
        down_dims=(8, 16),
        groups=4,
        time_dim=8,
        time_hidden=16,
    )


def _batch(horizon: int = 8, batch: int = 12) -> TensorDict:
    return TensorDict(
        {"observation": torch.randn(batch, 2, 5), "action": torch.rand(batch, horizon, 3) * 2 - 1}, [batch]
    )


def test_unet_shapes_and_its_refusals_name_the_argument():
    net = _unet()
    td = TensorDict(
        {
            "x_t": torch.randn(2, 8, 3),
            "t": torch.rand(2),
            "r": torch.rand(2),
            "observation": torch.randn(2, 2, 5),
        },
        [2],
    )
    assert net(td)["velocity"].shape == (2, 8, 3)
    with pytest.raises(ValueError, match=r"horizon 6 must be divisible by 2 \*\* \(levels - 1\) = 4"):
        ConditionalUnet1D((6, 3), FlatObsEncoder(5), down_dims=(8, 16, 32), groups=4)
    with pytest.raises(ValueError, match="divisible by groups=8"):
        ConditionalUnet1D((8, 3), FlatObsEncoder(5), down_dims=(12, 24))
    with pytest.raises(ValueError, match=r"'x_t' must be \[B, 8, 3\]"):
        net(td.set("x_t", torch.randn(2, 4, 3)))


def test_every_unet_parameter_gets_gradient_from_ddpm_and_meanflow():
    for make_loss in (DDPMLoss, MeanFlowLoss):
        torch.manual_seed(0)
        net = _unet()
        out = make_loss(net)(_batch())
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        missing = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
        assert missing == [] or (
            make_loss is DDPMLoss and all(n.startswith("interval_embed.") for n in missing)
        )


def test_meanflow_on_the_unet_uses_the_exact_jvp():
    """torch.func.jvp through convolutions and GroupNorm agrees with a finite difference along
    (dx_t, 0, 1)."""
    torch.manual_seed(0)
    net = _unet().double()
    x, r, t, obs = (
        torch.randn(3, 8, 3).double(),
        torch.full((3,), 0.2).double(),
        torch.full((3,), 0.7).double(),
        torch.randn(3, 2, 5).double(),
    )
    v = torch.randn(3, 8, 3).double()

    def u(x_, r_, t_):
        return net(TensorDict({"x_t": x_, "r": r_, "t": t_, "observation": obs}, [3]))["velocity"]

    _, dudt = torch.func.jvp(u, (x, r, t), (v, torch.zeros_like(r), torch.ones_like(t)))
    h = 1e-6
    numeric = (u(x + h * v, r, t + h) - u(x - h * v, r, t - h)) / (2 * h)
    assert torch.allclose(dudt, numeric, atol=1e-6)
    assert float(MeanFlowLoss(_unet())(_batch())["loss_meanflow"]) > 0


def test_dispersion_hooked_inside_the_unet_puts_gradient_on_that_layer():
    net = _unet()
    disp = Dispersion(net, ["mid", "down.1"], InfoNCEL2(0.5), weight=1.0)
    out = DDPMLoss(net, dispersion=disp)(_batch())
    out["loss_dispersive"].backward()
    assert set(out.keys()) >= {"dispersive_mid", "dispersive_down_1"}
    for name in (
        "mid.block2.conv_out.0.weight",
        "down.1.block1.film.1.weight",
        "down.0.block1.conv_in.0.weight",
    ):
        assert net.get_parameter(name).grad.abs().sum() > 0, name
    assert net.head[1].weight.grad is None  # after the hooked layers: no gradient from the dispersion


def test_spec_builds_the_unet_and_round_trips_through_a_checkpoint_dict():
    config = VelocityNetConfig(architecture="unet", unet_dims=(16, 32), time_scale=100.0, cond_hidden=None)
    spec = PolicySpec(
        chunk_len=8,
        action_dim=3,
        obs_dim=5,
        obs_horizon=2,
        net=config,
        sampler="ddpm",
        sampler_options={"diffusion_steps": 100, "beta_schedule": "squaredcos_cap_v2"},
    )
    assert PolicySpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    net = build_velocity_net(spec)
    assert isinstance(net, ConditionalUnet1D) and net.down_dims == (16, 32)
    assert net.time_embed[0].scale == 100.0 and isinstance(net.cond_embed, FlatObsEncoder)
    for bad, match in [
        ({"unet_dims": (12,)}, "divisible by unet_groups=8"),
        ({"unet_kernel": 4}, "odd"),
        ({"architecture": "transformer"}, "architecture"),
        ({"time_scale": 0.0}, "time_scale"),
    ]:
        with pytest.raises(ValueError, match=match):
            VelocityNetConfig(**bad)


def test_ema_power_follows_diffusion_policys_warm_up():
    ema = EMA(torch.nn.Linear(2, 2), decay=0.9999, power=0.75)
    assert ema.decay_at(2) == 0.0 and math.isclose(ema.decay_at(1001), 1 - 1000**-0.75)
    assert ema.decay_at(10**9) == 0.9999
    with pytest.raises(ValueError, match="power must be > 0"):
        EMA(torch.nn.Linear(2, 2), power=0.0)


def test_the_dp_preset_holds_diffusion_policys_defaults_on_every_task():
    from dm1.recipe import eval_paths
    from dm1.recipe.presets import DP_DEFAULTS, preset

    for task in ("square", "transport", "lift"):
        recipe = preset("dp", task)
        flat = recipe.flat()
        assert {k: flat[k] for k in DP_DEFAULTS} == DP_DEFAULTS, task
        assert recipe.eval_rows() == [("ddpm", 100), ("ddim", 10), ("ddim", 1)]
    paths = [p.name for p in eval_paths(preset("dp", "square"), __import__("pathlib").Path("out"))]
    assert paths == ["eval_nfe100.json", "eval_ddim_nfe10.json", "eval_ddim_nfe1.json"]
    assert preset("dp", "transport").data.demos == 100  # the task's demonstrations, DP's network
    image = preset("dp_image", "can")
    assert image.data.cameras == ("agentview", "robot0_eye_in_hand") and image.policy.image_backbone == "cnn"
    assert (image.data.chunk_len, image.data.obs_horizon, image.evaluation.act_steps) == (16, 2, 8)
    assert (image.policy.architecture, image.training.batch_size, image.training.lr) == ("unet", 64, 1e-4)
    assert preset("mf", "square").eval_rows() == [("meanflow", 1), ("meanflow", 2), ("meanflow", 5)]


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"samplers": ("ddim",)}, "one sampler per nfe row"),
        ({"samplers": ("ddim", "ddim", "ddim"), "nfe": (10, 10, 1)}, "repeat"),
        ({"samplers": ("ddim", "euler", "ddim")}, "samplers \\['euler'\\] do not fit objective 'ddpm'"),
        ({"samplers": ("ddim", "dpm", "ddim")}, "unknown sampler"),
    ],
)
def test_bad_evaluation_rows_are_refused(changes, match):
    from dm1.recipe.presets import preset

    with pytest.raises(ValueError, match=match):
        preset("dp", "square").with_(**changes)


def test_a_dp_recipe_trains_evaluates_its_rows_and_dm1_eval_switches_its_sampler(tmp_path, capsys):
    from dm1.eval.cli import main as eval_main
    from dm1.recipe import run
    from dm1.train import load_policy
    from tiny_recipe import TINY

    recipe = TINY.with_(
        name="dp",
        objective="ddpm",
        dispersion=None,
        options={"diffusion_steps": 8},
        architecture="unet",
        unet_dims=(8, 16),
        unet_groups=4,
        obs_horizon=2,
        nfe=(8, 2),
        samplers=("ddpm", "ddim"),
    )
    results = run(recipe, tmp_path / "run", tmp_path / "data")
    assert [(r["sampler"], r["nfe"]) for r in results] == [("ddpm", 8), ("ddim", 2)]
    assert sorted(p.name for p in (tmp_path / "run").glob("eval_*.json")) == [
        "eval_ddim_nfe2.json",
        "eval_nfe8.json",
    ]
    loaded = load_policy(tmp_path / "run" / "checkpoint.pt")
    assert isinstance(loaded.policy.sampler, DDPMSampler) and loaded.policy.nfe == 8
    assert loaded.spec.sampler_options == {"diffusion_steps": 8, "beta_schedule": "squaredcos_cap_v2"}
    assert isinstance(loaded.policy.velocity_net, ConditionalUnet1D)
    out = tmp_path / "ddim1.json"
    argv = [
        "--checkpoint",
        str(tmp_path / "run" / "checkpoint.pt"),
        "--episodes",
        "1",
        "--max-episode-steps",
        "8",
    ]
    result = eval_main([*argv, "--sampler", "ddim", "--nfe", "1", "--out", str(out), "--quiet"])
    assert (result["sampler"], result["nfe"]) == ("ddim", 1) and json.loads(out.read_text())[
        "sampler"
    ] == "ddim"
    for bad, match in [
        (["--sampler", "meanflow"], "--sampler: sampler 'meanflow' integrates a flow network"),
        (["--nfe", "9"], "--nfe: nfe must be in \\[1, diffusion_steps=8\\]"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            eval_main([*argv, *bad, "--out", str(tmp_path / "bad.json"), "--quiet"])
        assert exit_info.value.code == 2 and not (tmp_path / "bad.json").exists()
        assert re.search(match, capsys.readouterr().err)


def test_the_image_dp_network_trains_on_two_frames_of_each_camera():
    from dm1.recipe.presets import preset
    from dm1.recipe.runner import objective, policy_spec

    recipe = preset("dp_image", "can").with_(image_size=36, unet_dims=(8, 16), time_hidden=16, image_embed=8)
    spec = policy_spec(recipe, {"obs_dim": 9, "action_dim": 7})
    loss = objective(recipe, build_velocity_net(spec))
    images = {f"{c}_image": torch.randint(0, 255, (4, 2, 3, 36, 36), dtype=torch.uint8) for c in spec.cameras}
    batch = TensorDict(
        {"observation": torch.randn(4, 2, 9), "action": torch.rand(4, 16, 7) * 2 - 1, **images}, [4]
    )
    out = loss(batch)
    out["loss_ddpm"].backward()
    assert isinstance(loss.velocity_net, ConditionalUnet1D) and torch.isfinite(out["loss_ddpm"])
    assert loss.velocity_net.cond_embed.cnn["agentview"].parameters().__next__().grad is not None


def test_meanflow_trains_an_image_unet_with_random_shift_in_split_mode():
    """A U-Net has no hand-written JVP, so split mode takes a second (torch.func.jvp) pass over the
    r < t rows; that pass reuses the first pass's condition, so the camera's random shift (drawn once)
    does not make the two passes differ; with 2 draws per observation too."""
    from dm1.losses import MeanFlowLoss
    from dm1.nn import build_velocity_net
    from dm1.recipe.presets import preset
    from dm1.recipe.runner import policy_spec
    from dm1.tasks import get_task

    recipe = preset("dp_image", "can").with_(image_size=36, unet_dims=(8, 16), time_hidden=16, image_embed=8)
    spec = policy_spec(recipe, {"obs_dim": get_task("can").observation_dim("image"), "action_dim": 7})
    net = build_velocity_net(spec).train()
    assert not getattr(net, "has_time_derivative", False)
    b = 6
    td = TensorDict(
        {
            "observation": torch.randn(b, spec.obs_horizon, spec.obs_dim),
            "action": torch.rand(b, spec.chunk_len, 7) * 2 - 1,
            **{
                f"{c}_image": torch.randint(0, 256, (b, spec.obs_horizon, 3, 36, 36), dtype=torch.uint8)
                for c in spec.cameras
            },
        },
        [b],
    )
    for draws in (1, 2):
        out = MeanFlowLoss(net, observation_draws=draws)(td)
        out["loss_meanflow"].backward()
        assert torch.isfinite(out["loss_meanflow"])
