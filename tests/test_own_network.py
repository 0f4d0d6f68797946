"""A velocity network written by the user (a plain ``TensorDictModule``) works everywhere dm1's does:
every objective, with and without dispersion on one of its layers; ``FlowPolicy``; save and load."""

from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from dm1.losses import OBJECTIVES, Dispersion, InfoNCECosine
from dm1.nn import FlowPolicy
from dm1.samplers import EulerSampler, MeanFlowSampler, ShortCutSampler

H, A, OBS = 4, 3, 5


class TinyVelocity(nn.Module):
    """(x_t [B, H, A], r [B], t [B], observation [B, 1, OBS]) -> [B, H, A]."""

    def __init__(self) -> None:
        super().__init__()
        self.obs_mlp = nn.Sequential(nn.Linear(OBS, 16), nn.SiLU())
        self.trunk = nn.Sequential(nn.Linear(H * A + 2 + 16, 32), nn.SiLU(), nn.Linear(32, H * A))

    def forward(self, x_t, r, t, observation):
        z = self.obs_mlp(observation.flatten(1))
        return self.trunk(torch.cat([x_t.flatten(1), r[:, None], t[:, None], z], -1)).view_as(x_t)


def tiny_net(seed: int = 0) -> TensorDictModule:
    torch.manual_seed(seed)
    return TensorDictModule(TinyVelocity(), in_keys=["x_t", "r", "t", "observation"], out_keys=["velocity"])


def tiny_batch(batch: int = 16) -> TensorDict:
    g = torch.Generator().manual_seed(1)
    return TensorDict(
        {
            "observation": torch.randn(batch, 1, OBS, generator=g),
            "action": torch.rand(batch, H, A, generator=g) * 2 - 1,
        },
        [batch],
    )


@pytest.mark.parametrize("name", sorted(OBJECTIVES))
@pytest.mark.parametrize("with_dispersion", [False, True])
def test_every_objective_trains_the_users_network(name, with_dispersion):
    net = tiny_net()
    disp = Dispersion(net, ["module.obs_mlp"], InfoNCECosine(0.5), weight=1.0) if with_dispersion else None
    objective = OBJECTIVES[name](net, dispersion=disp)
    losses = objective(tiny_batch())
    keys = [k for k in losses.keys() if k.startswith("loss_")]
    main = f"loss_{objective.loss_name}"
    assert keys == ([main, "loss_dispersive"] if with_dispersion else [main])
    assert all(torch.isfinite(losses[k]) for k in keys)
    if with_dispersion:  # the regularizer alone puts gradient on the layer it hooks, and only upstream
        losses["loss_dispersive"].backward()
        hooked = net.module.obs_mlp[0].weight.grad
        assert hooked is not None and hooked.abs().sum() > 0
        assert net.module.trunk[2].weight.grad is None


@pytest.mark.parametrize(
    "sampler", [MeanFlowSampler(1), EulerSampler(3), ShortCutSampler(2)], ids=lambda s: type(s).__name__
)
def test_flow_policy_samples_the_users_network_for_any_batch_shape(sampler):
    policy = FlowPolicy(tiny_net(), sampler, action_shape=(H, A))
    assert policy.in_keys == ["observation"] and policy.out_keys == ["action"]
    assert policy.chunk_len == H and not policy.samples_at_tensor_level
    for batch in ([], [3], [2, 2]):
        out = policy(TensorDict({"observation": torch.randn(*batch, 1, OBS)}, batch))["action"]
        assert out.shape == (*batch, H, A) and out.abs().max() <= 1


def test_flow_policy_names_what_is_missing_or_inconsistent():
    net = tiny_net()
    with pytest.raises(ValueError, match="action_shape"):
        FlowPolicy(net, MeanFlowSampler(1))
    with pytest.raises(ValueError, match="action_shape must be"):
        FlowPolicy(net, MeanFlowSampler(1), action_shape=(H,))
    with pytest.raises(ValueError, match=r"sampler's keys \['t'\]"):
        FlowPolicy(
            TensorDictModule(TinyVelocity(), ["x_t", "r", "time", "observation"], ["velocity"]),
            MeanFlowSampler(1),
            action_shape=(H, A),
        )
    with pytest.raises(ValueError, match="'velocity'"):
        FlowPolicy(
            TensorDictModule(TinyVelocity(), ["x_t", "r", "t", "observation"], ["v"]),
            MeanFlowSampler(1),
            action_shape=(H, A),
        )
    with pytest.raises(ValueError, match="no in_keys"):
        FlowPolicy(TinyVelocity(), MeanFlowSampler(1), action_shape=(H, A))
    renamed = MeanFlowSampler(1)
    renamed.set_keys(time="time")  # renaming the sampler's key instead is the documented fix
    policy = FlowPolicy(
        TensorDictModule(TinyVelocity(), ["x_t", "r", "time", "observation"], ["velocity"]),
        renamed,
        action_shape=(H, A),
    )
    assert policy.in_keys == ["observation"]


def test_dm1_net_keeps_its_shape_and_rejects_a_different_one():
    from dm1.nn import FlowVelocityNet, MLPObsEncoder

    net = FlowVelocityNet((H, A), MLPObsEncoder(OBS), width=16, depth=1)
    assert FlowPolicy(net, MeanFlowSampler(1)).action_shape == (H, A)
    assert FlowPolicy(net, MeanFlowSampler(1), action_shape=(H, A)).samples_at_tensor_level
    with pytest.raises(ValueError, match="disagrees"):
        FlowPolicy(net, MeanFlowSampler(1), action_shape=(H + 1, A))


def test_the_users_network_saves_and_loads_with_weights_only():
    net, copy = tiny_net(0), tiny_net(1)
    buffer = io.BytesIO()
    torch.save(net.state_dict(), buffer)
    buffer.seek(0)
    copy.load_state_dict(torch.load(buffer, weights_only=True))
    obs, noise = torch.randn(2, 1, OBS), torch.randn(2, H, A)
    a, b = (
        FlowPolicy(m, MeanFlowSampler(1), action_shape=(H, A)).sample(obs, noise=noise) for m in (net, copy)
    )
    torch.testing.assert_close(a, b)


def test_dispersion_on_torchrl_diffusion_bc_moves_the_parameters_the_loss_trains():
    from torchrl.modules import DiffusionActor
    from torchrl.objectives import DiffusionBCLoss

    torch.manual_seed(0)
    score = nn.Sequential(nn.Linear(2 + 3 + 1, 32), nn.SiLU(), nn.Linear(32, 32), nn.SiLU(), nn.Linear(32, 2))
    bc_loss = DiffusionBCLoss(DiffusionActor(action_dim=2, score_network=score, num_steps=10))
    disp = Dispersion(bc_loss.actor_network, ["module.score_network.2"], InfoNCECosine(0.5), weight=1.0)
    data = TensorDict({"observation": torch.randn(16, 3), "action": torch.rand(16, 2) * 2 - 1}, [16])
    with disp.capture() as features:
        bc_loss(data)
    disp(features)["loss_dispersive"].backward()
    trained = dict(bc_loss.named_parameters())  # what an optimiser over loss.parameters() steps
    hooked = trained["actor_network_params.module.score_network.2.weight"].grad
    downstream = trained["actor_network_params.module.score_network.4.weight"].grad
    assert hooked is not None and hooked.abs().sum() > 0 and downstream is None
