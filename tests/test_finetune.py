"""A flow policy as PPO's stochastic actor: the stored noise makes the chunk's likelihood exact, the
exploration std stays in its bounds, the mean is the pretrained policy's chunk, and torchrl's
``ClipPPOLoss`` puts gradient on the velocity network and on the std."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, TensorDictModule, set_interaction_type
from torch import nn
from torchrl.objectives import ClipPPOLoss

from dm1.finetune import ExplorationHead, ExploringPolicy, collection_policy, exploration_actor
from dm1.nn import FlowPolicy, FlowVelocityNet, MLPObsEncoder
from dm1.samplers import EulerSampler, MeanFlowSampler, ShortCutSampler


def _policy(sampler=None) -> FlowPolicy:
    torch.manual_seed(0)
    return FlowPolicy(
        FlowVelocityNet((4, 2), MLPObsEncoder(3), width=32, depth=1), sampler or MeanFlowSampler(1)
    )


def _observation(batch: int = 6) -> TensorDict:
    return TensorDict(
        {"observation": torch.randn(batch, 1, 3, generator=torch.Generator().manual_seed(1))}, [batch]
    )


@pytest.mark.parametrize("sampler", [MeanFlowSampler(1), EulerSampler(3)])
def test_the_log_prob_of_a_chunk_is_the_gaussian_around_the_policys_chunk_from_the_stored_noise(sampler):
    policy = _policy(sampler)
    actor = exploration_actor(policy, init_std=0.07)
    td = collection_policy(actor, generator=torch.Generator().manual_seed(2))(_observation())
    mean = policy.sample(td["observation"], noise=td["chunk_noise"])  # the pretrained, deterministic chunk
    torch.testing.assert_close(td["loc"], mean)
    expected = torch.distributions.Normal(mean, 0.07).log_prob(td["action"]).sum((-2, -1))
    torch.testing.assert_close(td["action_log_prob"], expected)
    again = actor.get_dist(td.exclude("loc", "scale")).log_prob(td["action"])  # from the stored noise only
    torch.testing.assert_close(again, expected)
    assert not torch.allclose(td["action"], mean)


def test_the_deterministic_action_is_the_pretrained_chunk():
    policy = _policy()
    actor = exploration_actor(policy)
    td = _observation()
    td["chunk_noise"] = torch.randn(6, 4, 2)
    with set_interaction_type(InteractionType.DETERMINISTIC):
        action = actor(td.clone())["action"]
    torch.testing.assert_close(action, policy.sample(td["observation"], noise=td["chunk_noise"]))


def test_the_exploring_policy_draws_as_the_collector_does_and_leaves_the_actor_alone():
    """Evaluating it (the MCAP logs of exploring episodes) gives the executed part of the chunk from its
    own initial noise plus the std's noise, clamped to the action range, and changes nothing of the
    trained actor: its weights, its mode, the global random stream."""
    policy = _policy()
    actor = exploration_actor(policy, init_std=0.3, max_std=0.5, act_steps=2).train()
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    exploring = ExploringPolicy(actor.module[0], torch.Generator().manual_seed(3)).eval()
    torch.manual_seed(5)
    action = exploring(_observation())["action"]
    assert torch.rand(()) == torch.rand((), generator=torch.Generator().manual_seed(5))
    draws = torch.Generator().manual_seed(3)
    noise = torch.randn(6, 4, 2, generator=draws)
    loc = policy.sample(_observation()["observation"], noise=noise)[:, :2]
    expected = (loc + 0.3 * torch.randn(loc.shape, generator=draws)).clamp(-1, 1)
    torch.testing.assert_close(action, expected)
    assert exploring.chunk_len == 2 and actor.training and actor.module[0].policy.training
    assert all(torch.equal(v, before[k]) for k, v in actor.state_dict().items())
    assert not any(p.requires_grad for p in exploring.parameters())


def test_the_exploration_std_stays_in_its_bounds():
    head = ExplorationHead(_policy(), init_std=0.05, min_std=0.01, max_std=0.2)
    torch.testing.assert_close(head.std(), torch.full((4, 2), 0.05))
    with torch.no_grad():
        head.std_logit[0].fill_(1e4)
        head.std_logit[1].fill_(-1e4)
    torch.testing.assert_close(head.std()[:2], torch.tensor([[0.2, 0.2], [0.01, 0.01]]))


@pytest.mark.parametrize("sampler", [MeanFlowSampler(1), EulerSampler(3), ShortCutSampler(2)])
def test_clip_ppo_loss_puts_gradient_on_the_velocity_net_and_the_exploration_std(sampler):
    policy = _policy(sampler)
    actor = exploration_actor(policy)
    critic = TensorDictModule(
        nn.Sequential(nn.Flatten(-2), nn.Linear(3, 1)), ["observation"], ["state_value"]
    )
    td = collection_policy(actor)(_observation(16)).detach()
    td["advantage"] = torch.randn(16, 1)
    td["value_target"] = torch.randn(16, 1)
    loss = ClipPPOLoss(actor, critic, entropy_bonus=False)
    losses = loss(td)
    (losses["loss_objective"] + losses["loss_critic"]).backward()
    head = actor.module[0]
    assert head.std_logit.grad is not None and head.std_logit.grad.abs().sum() > 0
    for name, module in (
        ("cond_embed", policy.velocity_net.cond_embed),
        ("velocity net", policy.velocity_net),
    ):
        grads = [p.grad for p in module.parameters() if p.grad is not None]
        assert grads and sum(g.abs().sum() for g in grads) > 0, name


def test_the_dispersion_kept_in_fine_tuning_is_the_recipes_and_puts_gradient_on_cond_embed():
    """On the embedding of the observation, from the same forward pass as PPO's ratio: its gradient
    reaches ``cond_embed``'s parameters and nothing downstream of it."""
    from dm1.finetune.ppo import fine_tuning_dispersion
    from dm1.losses import Hinge, InfoNCEL2

    policy = _policy()
    net = policy.velocity_net
    hinge = fine_tuning_dispersion(net, {"dispersion": "hinge", "dispersion_kwargs": {"margin": 2.0}}, 0.1)
    assert isinstance(hinge.loss, Hinge) and hinge.loss.margin == 2.0 and hinge.layers == ["cond_embed"]
    hinge.remove()
    default = fine_tuning_dispersion(net, {"method": "mf"}, 0.1)  # a recipe without dispersion
    assert isinstance(default.loss, InfoNCEL2)
    default.remove()
    actor = exploration_actor(policy)
    critic = TensorDictModule(
        nn.Sequential(nn.Flatten(-2), nn.Linear(3, 1)), ["observation"], ["state_value"]
    )
    td = collection_policy(actor)(_observation(16)).detach()
    td["advantage"], td["value_target"] = torch.randn(16, 1), torch.randn(16, 1)
    dispersion = fine_tuning_dispersion(net, {"dispersion": "infonce_l2"}, 0.5)
    with dispersion.capture() as features:
        ClipPPOLoss(actor, critic, entropy_bonus=False)(td)
    dispersion(features)["loss_dispersive"].backward()
    grads = [p.grad for p in net.cond_embed.parameters() if p.grad is not None]
    assert grads and sum(g.abs().sum() for g in grads) > 0
    downstream = [p for name, p in net.named_parameters() if not name.startswith("cond_embed")]
    assert all(p.grad is None or not p.grad.any() for p in downstream)


def test_a_policy_without_the_tensor_path_and_bad_std_bounds_are_refused():
    wrapped = FlowPolicy(
        TensorDictModule(nn.Identity(), ["observation", "x_t", "r", "t"], ["velocity"]),
        MeanFlowSampler(1),
        action_shape=(4, 2),
    )
    with pytest.raises(TypeError, match="FlowVelocityNet"):
        ExplorationHead(wrapped)
    with pytest.raises(ValueError, match="min_std < init_std < max_std"):
        ExplorationHead(_policy(), init_std=0.5, max_std=0.2)
