"""``FlowPolicy``: a torchrl-callable actor sampling action chunks from a velocity network."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor

from dm1.nn.velocity import FlowVelocityNet
from dm1.samplers import FlowSampler, replace_sampler

__all__ = ["FlowPolicy"]


class FlowPolicy(TensorDictModuleBase):
    """Observation keys in, ``action`` chunk ``[*batch, horizon, action_dim]`` out.

    Works on any batch shape a torchrl env or collector hands it (``[]`` for one env, ``[N]`` for
    ``ParallelEnv``, ...). The number of network evaluations is ``policy.nfe`` (the sampler's), settable
    at inference time. Runs without gradient; call ``policy.eval()`` to switch off training-time
    augmentation.

    The hot path is tensor-level (:meth:`sample`): the TensorDict is read once and written once, the
    observation is encoded once per chunk, and for a :class:`~dm1.nn.FlowVelocityNet` the time features
    of the sampler's grid (``time_embed``/``interval_embed`` of the fixed ``(t_k, r_k)``) are computed
    once and reused until the sampler's grid or those embeddings' parameters change, so a 1-NFE call
    costs about one network forward.

    Any other network works too: a ``TensorDictModule`` (or any ``TensorDictModuleBase``) reading the
    sampler's keys ``x_t`` ``[B, H, A]``, ``r`` and ``t`` ``[B]`` plus its observation keys, and writing
    ``velocity`` ``[B, H, A]``. It is sampled through the sampler's TensorDict loop; its observation keys
    are its ``obs_keys`` if it has them, else its ``in_keys`` without the sampler's three, and its chunk
    shape is ``action_shape`` (its own attribute, or the argument). In torchrl's terms ``FlowPolicy`` is a
    deterministic-given-noise actor, a ``TensorDictModuleBase`` with ``in_keys``/``out_keys`` like
    ``Actor``: it goes wherever a policy module does (``env.rollout``, ``Collector``, and
    :class:`~torchrl.modules.MultiStepActorWrapper` for executing the chunk, :func:`dm1.envs.execute_chunks`).

    Args:
        velocity_net: a :class:`~dm1.nn.FlowVelocityNet`, or any TensorDict network as above.
        sampler: a :class:`~dm1.samplers.FlowSampler` matching how the network was trained.
        action_key: output key. Defaults to ``"action"``.
        generator: optional ``torch.Generator`` for reproducible noise.
        action_shape: ``(horizon, action_dim)`` of a chunk; needed when the network has no
            ``action_shape`` attribute, and must agree with it when it has one.

    Raises:
        ValueError: no action shape, a malformed one, or one that disagrees with the network's; a network
            without ``in_keys``, or one that does not read the sampler's keys or write its velocity.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dm1.nn import FlowVelocityNet, MLPObsEncoder
        >>> from dm1.samplers import MeanFlowSampler
        >>> policy = FlowPolicy(FlowVelocityNet((4, 2), MLPObsEncoder(3), width=32, depth=1), MeanFlowSampler(1))
        >>> policy(TensorDict({"observation": torch.randn(1, 3)}, []))["action"].shape
        torch.Size([4, 2])
    """

    def __init__(
        self,
        velocity_net: TensorDictModuleBase,
        sampler: FlowSampler,
        action_key: NestedKey = "action",
        generator: torch.Generator | None = None,
        action_shape: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        self.velocity_net = velocity_net
        self.sampler = sampler
        self.action_shape = _chunk_shape(velocity_net, action_shape)
        self.in_keys = _observation_keys(velocity_net, sampler)
        self.out_keys = [action_key]
        self.sampler.set_keys(action=action_key)
        if not self.samples_at_tensor_level:
            _check_sampler_keys(velocity_net, sampler)
        self.generator = generator
        self._features_key: tuple | None = None
        self._features: list[Tensor] = []

    @property
    def chunk_len(self) -> int:
        """``H``: actions per chunk (the first dimension of ``action_shape``)."""
        return self.action_shape[0]

    @property
    def nfe(self) -> int:
        """Network function evaluations per action chunk (NFE)."""
        return self.sampler.nfe

    @nfe.setter
    def nfe(self, value: int) -> None:
        self.sampler.nfe = value

    def use_sampler(self, name: str, nfe: int | None = None) -> None:
        """Sample with sampler ``name`` from now on (a key of :data:`dm1.samplers.SAMPLERS`), at ``nfe``
        (default: the current NFE): e.g. DDIM at 10 steps for a network trained with the DDPM objective.
        ``ValueError`` for a sampler of the other family (:func:`dm1.samplers.replace_sampler`)."""
        self.sampler = replace_sampler(self.sampler, name, nfe)
        self.sampler.set_keys(action=self.out_keys[0])

    @property
    def samples_at_tensor_level(self) -> bool:
        """Whether :meth:`sample` takes the tensor-level path (a :class:`~dm1.nn.FlowVelocityNet` with its
        own forward: :attr:`~dm1.nn.FlowVelocityNet.has_feature_path`) rather than the sampler's
        TensorDict loop."""
        return isinstance(self.velocity_net, FlowVelocityNet) and self.velocity_net.has_feature_path

    @torch.no_grad()
    def step_time_features(self, device=None, dtype=torch.float32) -> list[Tensor]:
        """``K`` tensors ``[1, 2 * time_dim]``: the network's time features at the sampler's steps.

        Cached; recomputed when the NFE, the sampler's class, the device or dtype, or a parameter of
        ``time_embed``/``interval_embed`` (its in-place version counter: optimiser steps, EMA updates,
        ``load_state_dict``) changes. Only for a network with :attr:`FlowVelocityNet.has_feature_path`.
        """
        net = self.velocity_net
        params = [*net.time_embed.parameters(), *net.interval_embed.parameters()]
        key = (
            self.sampler.nfe,
            type(self.sampler),
            torch.device(device) if device is not None else None,
            dtype,
            tuple((id(p), p._version) for p in params),
        )
        if key != getattr(self, "_features_key", None):  # absent on instances restored without __init__
            self._features = [
                net.time_features(r.reshape(1), t.reshape(1))
                for t, r, _ in self.sampler.steps(device=device, dtype=dtype)
            ]
            self._features_key = key
        return self._features

    @torch.no_grad()
    def sample(self, *observation: Tensor, noise: Tensor | None = None, time_features=None) -> Tensor:
        """Tensor-level sampling: observation tensors (``in_keys`` order, batch ``[B]``) -> ``[B, H, A]``.

        Args:
            observation: one tensor per ``in_keys`` entry, each with leading batch dimension ``B``.
            noise: ``[B, H, A]`` initial noise (``t = 1``); drawn with ``generator`` when ``None``.
            time_features: :meth:`step_time_features` to use instead of the cached ones (a frozen
                export passes its own copy).
        """
        if not self.samples_at_tensor_level:
            return self._sample_through_tensordict(observation, noise)
        return self.differentiable_sample(*observation, noise=noise, time_features=time_features)

    def differentiable_sample(
        self, *observation: Tensor, noise: Tensor | None = None, time_features=None
    ) -> Tensor:
        """:meth:`sample` with autograd on: the chunk ``[B, H, A]`` as a function of the network's weights
        (the observation encoder's and the velocity head's; the step time features are constants), for
        fine-tuning (:mod:`dm1.finetune`). Only for a network with the tensor-level path
        (:attr:`samples_at_tensor_level`); ``TypeError`` otherwise."""
        if not self.samples_at_tensor_level:
            raise TypeError(
                f"differentiable_sample needs a FlowVelocityNet with its own forward, not "
                f"{type(self.velocity_net).__name__}"
            )
        net = self.velocity_net
        batch = observation[0].shape[0]
        condition = net.cond_embed(*observation)
        noise = self._noise(batch, observation[0].device) if noise is None else noise
        if time_features is None:
            time_features = self.step_time_features(device=noise.device, dtype=noise.dtype)

        def velocity_at(k: int, x: Tensor, t: Tensor, r: Tensor) -> Tensor:
            return net.velocity_from_features(x, time_features[k].expand(batch, -1), condition)

        return self.sampler.integrate(noise, velocity_at, self.generator)

    def _noise(self, batch: int, device) -> Tensor:
        return torch.randn((batch, *self.action_shape), generator=self.generator, device=device)

    def _sample_through_tensordict(self, observation: tuple[Tensor, ...], noise: Tensor | None) -> Tensor:
        """Any network: the sampler's TensorDict loop (the observation encoded once if it can be)."""
        batch = observation[0].shape[0]
        td = TensorDict(dict(zip(self.in_keys, observation, strict=True)), [batch])
        if hasattr(self.velocity_net, "encode"):
            td = self.velocity_net.encode(td)
        noise = self._noise(batch, observation[0].device) if noise is None else noise
        sampled = self.sampler(td, self.velocity_net, noise, generator=self.generator)
        return sampled.get(self.sampler.tensor_keys.action)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch_shape = tensordict.batch_size
        observation = []
        for key in self.in_keys:
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(
                    f"FlowPolicy: observation key {key!r} missing; input has {list(tensordict.keys())}"
                )
            observation.append(value.reshape(-1, *value.shape[len(batch_shape) :]))
        action = self.sample(*observation)
        tensordict.set(self.out_keys[0], action.reshape(*batch_shape, *self.action_shape))
        return tensordict


def _chunk_shape(velocity_net: TensorDictModuleBase, action_shape: Sequence[int] | None) -> tuple[int, int]:
    """``(H, A)`` from the argument or the network's ``action_shape``; ``ValueError`` naming what is off."""
    own = getattr(velocity_net, "action_shape", None)
    if action_shape is None and own is None:
        raise ValueError(
            f"FlowPolicy needs action_shape=(horizon, action_dim): {type(velocity_net).__name__} has no "
            "action_shape attribute"
        )
    shape = tuple(action_shape if action_shape is not None else own)
    if len(shape) != 2 or not all(isinstance(n, int) and n >= 1 for n in shape):
        raise ValueError(f"action_shape must be (horizon, action_dim) of positive ints, got {shape}")
    if own is not None and tuple(own) != shape:
        raise ValueError(f"action_shape={shape} disagrees with the network's action_shape {tuple(own)}")
    return shape


def _observation_keys(velocity_net: TensorDictModuleBase, sampler: FlowSampler) -> list[NestedKey]:
    """The network's ``obs_keys``, else its ``in_keys`` without the sampler's ``x_t``/``r``/``t``."""
    in_keys = getattr(velocity_net, "in_keys", None)
    if in_keys is None:
        raise ValueError(f"{type(velocity_net).__name__} has no in_keys: wrap it in a TensorDictModule")
    obs_keys = getattr(velocity_net, "obs_keys", None)
    if obs_keys is None:
        keys = sampler.tensor_keys
        obs_keys = [k for k in in_keys if k not in (keys.noisy_action, keys.interval_start, keys.time)]
    if not obs_keys:
        raise ValueError(f"the velocity net reads no observation key (its in_keys are {list(in_keys)})")
    return list(obs_keys)


def _check_sampler_keys(velocity_net: TensorDictModuleBase, sampler: FlowSampler) -> None:
    """A network sampled through the sampler's TensorDict loop reads its ``x_t``/``r``/``t`` and writes
    its ``velocity``; ``ValueError`` naming the keys otherwise."""
    keys = sampler.tensor_keys
    in_keys = list(velocity_net.in_keys)
    missing = [k for k in (keys.noisy_action, keys.interval_start, keys.time) if k not in in_keys]
    if missing:
        raise ValueError(
            f"the velocity net does not read the sampler's keys {missing} (its in_keys are {in_keys}); "
            "rename its inputs or call sampler.set_keys(noisy_action=..., interval_start=..., time=...)"
        )
    out_keys = getattr(velocity_net, "out_keys", None)
    if out_keys is not None and keys.velocity not in out_keys:
        raise ValueError(
            f"the velocity net does not write the sampler's key {keys.velocity!r} (its out_keys are "
            f"{list(out_keys)}); rename its output or call sampler.set_keys(velocity=...)"
        )
