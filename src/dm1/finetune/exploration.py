"""A pretrained flow policy as a stochastic policy with an exact likelihood, for PPO (torchrl's
``ClipPPOLoss``).

A dm1 policy maps initial noise ``z`` ``[H, A]`` and the observation to a chunk ``f(z, o)`` (1 network
evaluation for MeanFlow, K Euler steps for ReFlow or ShortCut), deterministically. Fine-tuning makes it
stochastic with bounded, learnable exploration noise on the chunk:

    z ~ N(0, I)  (drawn at collection, stored with the transition: ``chunk_noise``)
    a ~ N(f(z, o), diag(sigma^2)),  sigma in [min_std, max_std], one per (step, action dim) of the chunk

Given the stored ``z``, ``log pi(a | o, z)`` is the Gaussian's, exact, so PPO's ratio is too (ReinFlow's
construction, here with the noise on the chunk rather than inside the chain). One chunk is one decision.
Actions are in the policy's normalised units, as :class:`~dm1.nn.FlowPolicy`'s.

- :class:`ChunkNoise` writes ``chunk_noise``: the first module of the collection policy;
- :class:`ExplorationHead` reads the observation keys and ``chunk_noise``, writes ``loc`` (the chunk,
  differentiable in the network's weights: :meth:`~dm1.nn.FlowPolicy.differentiable_sample`) and
  ``scale``;
- :func:`exploration_actor` wraps the head in torchrl's ``ProbabilisticActor`` over :class:`ChunkNormal`
  (``action`` and ``action_log_prob`` out): the ``actor_network`` of ``ClipPPOLoss``, and with
  :class:`ChunkNoise` in front, the collector's policy (:func:`collection_policy`);
- :class:`ExploringPolicy`: a frozen copy of the same draw as a policy :func:`dm1.eval.evaluate` runs,
  so that episodes like the ones PPO collects can be logged (MCAP) without touching the collector.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import Tensor, distributions, nn
from torchrl.modules import ProbabilisticActor

from dm1.nn import FlowPolicy
from dm1.utils.checks import check_range

__all__ = [
    "ChunkNoise",
    "ChunkNormal",
    "ExplorationHead",
    "ExploringPolicy",
    "collection_policy",
    "exploration_actor",
]

NOISE_KEY = "chunk_noise"


class ChunkNormal(distributions.Independent):
    """A Normal over a whole chunk ``[*B, H, A]``: ``log_prob`` sums over the chunk's 2 event dims."""

    def __init__(self, loc: Tensor, scale: Tensor) -> None:
        super().__init__(distributions.Normal(loc, scale), 2)

    @property
    def deterministic_sample(self) -> Tensor:
        """The chunk without exploration noise (torchrl's deterministic interaction)."""
        return self.mean


class ChunkNoise(TensorDictModuleBase):
    """Writes ``chunk_noise`` ``[*batch, H, A] ~ N(0, I)``, the initial noise of the next chunk.

    Args:
        action_shape: ``(H, A)`` of a chunk.
        noise_key: output key. Defaults to ``"chunk_noise"``.
        generator: optional ``torch.Generator`` for reproducible collection.
    """

    def __init__(self, action_shape: Sequence[int], noise_key: NestedKey = NOISE_KEY, generator=None) -> None:
        super().__init__()
        self.action_shape = tuple(action_shape)
        self.in_keys, self.out_keys = [], [noise_key]
        self.generator = generator

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = (*tensordict.batch_size, *self.action_shape)
        noise = torch.randn(shape, generator=self.generator, device=tensordict.device)
        return tensordict.set(self.out_keys[0], noise)


class ExplorationHead(TensorDictModuleBase):
    """``loc`` = the executed part of the policy's chunk from ``chunk_noise`` (with gradient), ``scale``
    = the exploration std: both ``[*B, act_steps, A]``.

    The std is one learnable value per (executed step, action dim), ``min_std + (max_std - min_std)
    * sigmoid(theta)``, so it stays in ``[min_std, max_std]`` whatever the optimiser does.

    Args:
        policy: a :class:`~dm1.nn.FlowPolicy` on a :class:`~dm1.nn.FlowVelocityNet` (any NFE: 1 for
            MeanFlow, K for ReFlow or ShortCut); its network's weights are this module's.
        init_std: the std at the start, in normalised action units. Defaults to ``0.05``.
        min_std, max_std: its bounds. Default ``0.01`` and ``0.2``.
        noise_key: the stored initial noise. Defaults to ``"chunk_noise"``.
        act_steps: the first actions of each chunk that are executed, the decision PPO scores (the rest
            of the chunk never reaches the env). Defaults to the whole chunk.

    Raises:
        TypeError: a policy without the tensor-level path (:meth:`FlowPolicy.differentiable_sample`).
        ValueError: bounds that do not hold ``0 < min_std < init_std < max_std``, or ``act_steps``
            outside ``[1, H]``.
    """

    def __init__(
        self,
        policy: FlowPolicy,
        init_std: float = 0.05,
        min_std: float = 0.01,
        max_std: float = 0.2,
        noise_key: NestedKey = NOISE_KEY,
        act_steps: int | None = None,
    ) -> None:
        super().__init__()
        if not policy.samples_at_tensor_level:
            raise TypeError(
                f"ExplorationHead needs a FlowPolicy on a FlowVelocityNet, got one on "
                f"{type(policy.velocity_net).__name__}"
            )
        if not 0 < min_std < init_std < max_std:
            raise ValueError(
                f"exploration std needs 0 < min_std < init_std < max_std, got {min_std}, {init_std}, {max_std}"
            )
        horizon, action_dim = policy.action_shape
        self.act_steps = horizon if act_steps is None else act_steps
        check_range("act_steps", self.act_steps, low=1, high=horizon, suffix="(the policy's chunk length)")
        self.policy, self.min_std, self.max_std = policy, min_std, max_std
        fraction = (init_std - min_std) / (max_std - min_std)
        logit = math.log(fraction / (1 - fraction))
        self.std_logit = nn.Parameter(torch.full((self.act_steps, action_dim), logit))
        self.in_keys = [*policy.in_keys, noise_key]
        self.out_keys = ["loc", "scale"]

    def std(self) -> Tensor:
        """``[act_steps, A]``: the exploration std, in ``[min_std, max_std]``."""
        return self.min_std + (self.max_std - self.min_std) * torch.sigmoid(self.std_logit)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        flat = tensordict.select(*self.in_keys).reshape(-1)  # any batch shape -> [B]
        *obs_keys, noise_key = self.in_keys
        loc = self.policy.differentiable_sample(*(flat.get(k) for k in obs_keys), noise=flat.get(noise_key))
        loc = loc.reshape(*tensordict.batch_size, *self.policy.action_shape)[..., : self.act_steps, :]
        tensordict.set("loc", loc)
        return tensordict.set("scale", self.std().expand_as(loc))


def exploration_actor(policy: FlowPolicy, **head_options) -> ProbabilisticActor:
    """PPO's actor over ``policy``: :class:`ExplorationHead` (``head_options``: its std settings) and a
    :class:`ChunkNormal`; writes ``action`` and ``action_log_prob`` (sampled at collection, the mean
    under ``InteractionType.DETERMINISTIC``)."""
    return ProbabilisticActor(
        ExplorationHead(policy, **head_options),
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=ChunkNormal,
        return_log_prob=True,
        default_interaction_type=InteractionType.RANDOM,
    )


def collection_policy(actor: ProbabilisticActor, generator=None) -> TensorDictSequential:
    """:class:`ChunkNoise` then ``actor``: what a collector runs, so that every transition stores the
    noise its chunk was drawn from."""
    head = actor.module[0]
    return TensorDictSequential(ChunkNoise(head.policy.action_shape, head.in_keys[-1], generator), actor)


class ExploringPolicy(TensorDictModuleBase):
    """The collection policy's draw as an evaluation policy: ``action`` ``[*B, act_steps, A]`` = the
    executed part of the chunk from fresh initial noise, plus the exploration noise at ``head``'s std,
    clamped to ``[-1, 1]`` (the evaluation's action range; the collector's env clips the same actions
    in the controller). A frozen copy of ``head`` (its weights now), so evaluating it leaves the trained
    actor's weights, mode and random streams alone; ``chunk_len`` is ``act_steps``: each drawn chunk is
    executed whole, as one PPO decision is.

    Args:
        head: the actor's :class:`ExplorationHead`.
        generator: the ``torch.Generator`` of both draws (``None``: torch's global one).
    """

    def __init__(self, head: ExplorationHead, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.head = copy.deepcopy(head).requires_grad_(False)
        self.noise = ChunkNoise(head.policy.action_shape, head.in_keys[-1], generator)
        self.generator = generator
        self.in_keys, self.out_keys = list(head.policy.in_keys), ["action"]
        self.chunk_len = head.act_steps

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            drawn = self.head(self.noise(tensordict.select(*self.in_keys).clone()))
            loc, scale = drawn.get("loc"), drawn.get("scale")
            noise = torch.randn(loc.shape, generator=self.generator, device=loc.device)
            return tensordict.set("action", (loc + scale * noise).clamp(-1.0, 1.0))
