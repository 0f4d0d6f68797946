"""Networks: shapes, named embeddings, ViT under forward-mode AD, augmentation, FlowPolicy batching."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from dm1.losses import Dispersion, InfoNCEL2, MeanFlowLoss
from dm1.nn import (
    ConvEncoder,
    FlowPolicy,
    FlowVelocityNet,
    ImageObsEncoder,
    MLPObsEncoder,
    PixelConv2d,
    RandomShift,
    SinusoidalEmbedding,
    ViTEncoder,
)
from dm1.samplers import MeanFlowSampler


def test_velocity_net_shapes_and_named_embeddings():
    net = FlowVelocityNet((4, 7), MLPObsEncoder(19, obs_horizon=2), width=64, depth=2)
    names = dict(net.named_modules())
    assert {"time_embed", "interval_embed", "cond_embed", "trunk"} <= set(names)
    td = TensorDict(
        {
            "x_t": torch.randn(5, 4, 7),
            "r": torch.rand(5),
            "t": torch.rand(5),
            "observation": torch.randn(5, 2, 19),
        },
        [5],
    )
    assert net(td)["velocity"].shape == (5, 4, 7)
    td["observation"] = torch.randn(5, 1, 19)
    with pytest.raises(ValueError, match="observation"):
        net(td)


def test_sinusoidal_embedding_on_raw_times():
    emb = SinusoidalEmbedding(16)
    out = emb(torch.tensor([0.0, 0.5, 1.0]))
    assert out.shape == (3, 16)
    torch.testing.assert_close(out[0, 8:], torch.ones(8))  # cos(0) = 1
    with pytest.raises(ValueError, match="even"):
        SinusoidalEmbedding(7)


@pytest.mark.parametrize(("size", "patches"), [(84, 81), (96, 121), (32, 9)])
def test_vit_patch_count(size, patches):
    vit = ViTEncoder(size, embed_dim=16, heads=2)
    assert vit.num_patches == patches
    assert vit(torch.randint(0, 256, (2, 3, size, size), dtype=torch.uint8)).shape == (2, patches, 16)
    with pytest.raises(ValueError, match="images"):
        vit(torch.zeros(2, 3, size + 1, size + 1))


@pytest.mark.parametrize(("size", "patches"), [(84, 49), (96, 64), (36, 1)])
def test_conv_encoder_token_count(size, patches):
    cnn = ConvEncoder(size, embed_dim=16)
    assert cnn.num_patches == patches
    assert cnn(torch.randint(0, 256, (2, 3, size, size), dtype=torch.uint8)).shape == (2, patches, 16)
    with pytest.raises(ValueError, match="images"):
        cnn(torch.zeros(2, 3, size + 1, size + 1))
    with pytest.raises(ValueError, match="image_size"):
        ConvEncoder(32)


def test_random_shift_only_in_training():
    shift = RandomShift(4)
    images = torch.rand(6, 3, 32, 32)
    assert torch.equal(shift.eval()(images), images)
    shifted = shift.train()(images)
    assert shifted.shape == images.shape and not torch.equal(shifted, images)
    # an integer translation: the centre of every image is a shifted copy of the original
    centre = images[:, :, 4:-4, 4:-4]
    found = [
        any(
            torch.equal(shifted[i, :, 4 + dy : 28 + dy, 4 + dx : 28 + dx], centre[i])
            for dy in range(-4, 5)
            for dx in range(-4, 5)
        )
        for i in range(6)
    ]
    assert all(found)


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_random_shift_is_a_clamped_translation_by_its_drawn_offsets(dtype):
    """Output pixel (y, x) of image i is input pixel (clamp(y + dy_i - pad), clamp(x + dx_i - pad)), with
    (dy_i, dx_i) the i-th row of one ``randint(0, 2 pad + 1, [N, 2])`` draw; uint8 in, uint8 out."""
    pad, n, h, w = 3, 5, 11, 13
    images = torch.randint(0, 256, (n, 2, h, w), dtype=torch.uint8).to(dtype)
    torch.manual_seed(4)
    shifted = RandomShift(pad).train()(images)
    torch.manual_seed(4)
    offsets = torch.randint(0, 2 * pad + 1, (n, 2))
    rows = (torch.arange(h)[None] + offsets[:, :1] - pad).clamp(0, h - 1)  # [N, H]
    cols = (torch.arange(w)[None] + offsets[:, 1:] - pad).clamp(0, w - 1)  # [N, W]
    expected = torch.stack([images[i][:, rows[i]][:, :, cols[i]] for i in range(n)])
    assert shifted.dtype == dtype and torch.equal(shifted, expected)


@pytest.mark.parametrize(("dtype", "net_dtype"), [(torch.uint8, torch.float32), (torch.float32, torch.float32), (torch.uint8, torch.float64), (torch.float64, torch.float64)])  # fmt: skip
def test_pixel_conv_is_the_conv_of_centred_pixels(dtype, net_dtype):
    """PixelConv2d(frames) == Conv2d(frames in [0, 1] - 0.5) with the same parameters, values and
    gradients, in the network's dtype; its state dict is a Conv2d's."""
    torch.manual_seed(0)
    frames = torch.randint(0, 256, (3, 3, 20, 20), dtype=torch.uint8)
    pixels = frames.to(net_dtype) / 255.0
    folded = PixelConv2d(3, 5, 8, stride=4).to(net_dtype)
    plain = nn.Conv2d(3, 5, 8, stride=4).to(net_dtype)
    plain.load_state_dict(folded.state_dict())
    out = folded(frames if dtype == torch.uint8 else pixels)
    expected = plain(pixels - 0.5)
    assert out.dtype == net_dtype
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
    weights = torch.randn_like(out)
    (out * weights).sum().backward()
    (expected * weights).sum().backward()
    torch.testing.assert_close(folded.weight.grad, plain.weight.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(folded.bias.grad, plain.bias.grad, rtol=1e-4, atol=1e-4)


def image_net(cameras=("agentview",), size=36, backbone="vit"):
    enc = ImageObsEncoder(
        cameras,
        proprio_dim=5,
        image_size=size,
        backbone=backbone,
        embed_dim=16,
        heads=2,
        camera_dim=16,
        out_dim=16,
    )
    return FlowVelocityNet((4, 3), enc, width=32, depth=1)


def image_batch(b=6, cameras=("agentview",), size=36):
    data = {"observation": torch.randn(b, 1, 5), "action": torch.rand(b, 4, 3) * 2 - 1}
    for cam in cameras:
        data[f"{cam}_image"] = torch.randint(0, 256, (b, 1, 3, size, size), dtype=torch.uint8)
    return TensorDict(data, [b])


@pytest.mark.parametrize("backbone", ["vit", "cnn"])
def test_meanflow_jvp_through_the_backbone_with_dispersion_on_the_condition(backbone):
    cameras = ("agentview", "robot0_eye_in_hand")
    net = image_net(cameras, backbone=backbone)
    assert list(net.cond_embed.backbones) == list(cameras)
    disp = Dispersion(net, ["cond_embed", f"cond_embed.{backbone}.agentview"], InfoNCEL2(0.5), 0.5)
    out = MeanFlowLoss(net, jvp="fused", dispersion=disp)(image_batch(cameras=cameras))
    (out["loss_meanflow"] + out["loss_dispersive"]).backward()
    for camera in cameras:
        for name, param in net.cond_embed.backbones[camera].named_parameters():
            assert param.grad is not None and param.grad.abs().sum() > 0, (camera, name)
    # the regularizer alone reaches the hooked backbone too
    net.zero_grad()
    disp_only = Dispersion(net, [f"cond_embed.{backbone}.agentview"], InfoNCEL2(0.5), 1.0)
    MeanFlowLoss(net, jvp="fused", dispersion=disp_only)(image_batch(cameras=cameras))[
        "loss_dispersive"
    ].backward()
    first = next(net.cond_embed.backbones["agentview"].parameters())
    assert first.grad is not None and first.grad.abs().sum() > 0


def test_image_encoder_names_an_unknown_backbone():
    with pytest.raises(ValueError, match="backbone must be one of"):
        ImageObsEncoder(["agentview"], 5, backbone="resnet")


@pytest.mark.parametrize("backbone", ["vit", "cnn"])
def test_image_net_with_random_shift_trains_in_split_mode_as_in_fused_mode(backbone):
    """The hand-written JVP reuses the one forward pass, so the random shift is drawn once, as in fused:
    the same losses (the dispersion's on the condition included) and the same gradient on every
    parameter (what lets the image presets take the cheaper split path)."""
    net, td = image_net(backbone=backbone), image_batch()
    results = []
    for mode in ("split", "fused"):
        net.zero_grad()
        torch.manual_seed(5)
        disp = Dispersion(net, ["cond_embed"], InfoNCEL2(0.5), 0.5)
        out = MeanFlowLoss(net, jvp=mode, dispersion=disp)(td)
        (out["loss_meanflow"] + out["loss_dispersive"]).backward()
        first = next(net.cond_embed.backbones["agentview"].parameters()).grad
        assert first is not None and first.abs().sum() > 0
        grads = {name: p.grad.clone() for name, p in net.named_parameters() if p.grad is not None}
        results.append((out["mse"].detach(), out["loss_dispersive"].detach(), grads))
    (mse, disp_loss, grads), (mse_f, disp_f, grads_f) = results
    torch.testing.assert_close(mse, mse_f, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(disp_loss, disp_f, rtol=1e-4, atol=1e-6)
    assert grads.keys() == grads_f.keys()
    for name in grads:
        torch.testing.assert_close(grads[name], grads_f[name], rtol=1e-3, atol=1e-6, msg=name)


@pytest.mark.parametrize("batch_shape", [(), (3,), (2, 3)])
def test_flow_policy_batch_shapes_and_steps(batch_shape):
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1)
    policy = FlowPolicy(net, MeanFlowSampler(1))
    td = TensorDict({"observation": torch.randn(*batch_shape, 1, 3)}, batch_shape)
    out = policy(td)
    assert out["action"].shape == (*batch_shape, 4, 2)
    assert policy.in_keys == ["observation"] and policy.out_keys == ["action"]
    calls = []
    net.trunk.register_forward_hook(lambda *a: calls.append(1))
    policy.nfe = 5
    policy(td)
    assert len(calls) == 5 and policy.sampler.nfe == 5


class _TensorDictOnlyNet(FlowVelocityNet):
    """A subclass with its own forward: the policy must sample it through the TensorDict interface."""

    def forward(self, tensordict):
        return super().forward(tensordict)


@pytest.mark.parametrize("nfe", [1, 3])
@pytest.mark.parametrize("interval", ["length", "start"])
def test_policy_hot_path_equals_the_sampler_tensordict_loop(nfe, interval):
    """The tensor-level path (cached time features, one TensorDict read/write) gives the sampler's
    TensorDict loop's actions: bit for bit at batch 1 (what each evaluation env runs), to float rounding
    for a batch."""
    torch.manual_seed(0)
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=2, interval=interval).eval()
    policy = FlowPolicy(net, MeanFlowSampler(nfe))
    for batch in (1, 6):
        obs, noise = torch.randn(batch, 1, 3), torch.randn(batch, 4, 2)
        fast = policy.sample(obs, noise=noise)
        reference = policy.sampler(net.encode(TensorDict({"observation": obs}, [batch])), net, noise)
        if batch == 1:
            assert torch.equal(fast, reference["action"])
        torch.testing.assert_close(fast, reference["action"], rtol=1e-6, atol=1e-6)
        generic = FlowPolicy(
            _TensorDictOnlyNet((4, 2), MLPObsEncoder(3), width=16, depth=2, interval=interval),
            MeanFlowSampler(nfe),
        )
        generic.velocity_net.load_state_dict(net.state_dict())
        assert not generic.velocity_net.has_feature_path
        torch.testing.assert_close(generic.eval().sample(obs, noise=noise), fast, rtol=1e-6, atol=1e-6)


def test_policy_time_feature_cache_follows_weights_and_grid():
    """The cached step features are recomputed after an in-place weight change (optimiser step, EMA,
    load_state_dict) and after an NFE change, so the policy never samples with stale time features."""
    torch.manual_seed(0)
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1)
    policy = FlowPolicy(net, MeanFlowSampler(2)).eval()
    obs, noise = torch.randn(1, 1, 3), torch.randn(1, 4, 2)
    policy.sample(obs, noise=noise)
    with torch.no_grad():
        next(net.time_embed.parameters()).add_(0.5)
        next(net.interval_embed.parameters()).mul_(2.0)
    reference = policy.sampler(net.encode(TensorDict({"observation": obs}, [1])), net, noise)["action"]
    assert torch.equal(policy.sample(obs, noise=noise), reference)
    policy.nfe = 3
    assert len(policy.step_time_features()) == 3
    reference = policy.sampler(net.encode(TensorDict({"observation": obs}, [1])), net, noise)["action"]
    assert torch.equal(policy.sample(obs, noise=noise), reference)


def test_flow_policy_missing_key():
    policy = FlowPolicy(FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1), MeanFlowSampler(1))
    with pytest.raises(KeyError, match="observation"):
        policy(TensorDict({"obs": torch.randn(2, 1, 3)}, [2]))


def test_policy_encodes_the_observation_once_per_chunk():
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1)
    calls = []
    net.cond_embed.register_forward_hook(lambda *a: calls.append(1))
    td = TensorDict({"observation": torch.randn(5, 1, 3)}, [5])
    policy = FlowPolicy(net, MeanFlowSampler(8), generator=torch.Generator().manual_seed(5))
    cached = policy(td.clone())["action"]
    assert len(calls) == 1
    noise = torch.randn(5, 4, 2, generator=torch.Generator().manual_seed(5))
    uncached = MeanFlowSampler(8)(td.clone(), net, noise)["action"]  # encoder at every evaluation
    assert len(calls) == 9
    torch.testing.assert_close(cached, uncached)


def test_policy_restored_without_init_still_samples():
    """Copies made without ``__init__`` (state restored attribute by attribute) lack the feature cache;
    the policy builds it on first use."""
    import pickle

    policy = FlowPolicy(
        FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1), MeanFlowSampler(1)
    ).eval()
    obs, noise = torch.randn(1, 1, 3), torch.randn(1, 4, 2)
    expected = policy.sample(obs, noise=noise)
    state = pickle.loads(pickle.dumps(policy)).__dict__
    bare = FlowPolicy.__new__(FlowPolicy)
    bare.__dict__.update({k: v for k, v in state.items() if k not in ("_features_key", "_features")})
    assert torch.equal(bare.sample(obs, noise=noise), expected)


def test_a_spec_stored_before_embed_activation_existed_reads_as_mish():
    from dm1.nn import PolicySpec

    stored = PolicySpec(chunk_len=4, action_dim=7, obs_dim=19).to_dict()
    assert stored.pop("embed_activation") == "silu"  # today's default
    assert PolicySpec.from_dict(stored).net.embed_activation == "mish"  # what such checkpoints trained with
    assert PolicySpec.from_dict(stored | {"embed_activation": "silu"}).net.embed_activation == "silu"


def test_a_spec_or_recipe_stored_under_a_former_field_name_reads_under_todays():
    """``vit_embed`` (before 2026-12-25) is ``image_embed``: a stored spec reads as the same network, and
    ``--resume`` compares a stored recipe under today's names."""
    from dm1.nn import PolicySpec, VelocityNetConfig
    from dm1.nn.net_config import with_current_names

    spec = PolicySpec(chunk_len=4, action_dim=7, obs_dim=9, net=VelocityNetConfig(image_embed=16))
    stored = spec.to_dict()
    stored["vit_embed"] = stored.pop("image_embed")
    assert PolicySpec.from_dict(stored) == spec
    assert with_current_names({"vit_embed": 16, "lr": 1e-3}) == {"image_embed": 16, "lr": 1e-3}
