"""``FlowPolicy``: a torchrl-callable actor sampling action chunks from a velocity network."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from dm1.samplers import FlowSampler

__all__ = ["FlowPolicy"]


class FlowPolicy(TensorDictModuleBase):
    """Observation keys in, ``action`` chunk ``[*batch, horizon, action_dim]`` out.

    Works on any batch shape a torchrl env or collector hands it (``[]`` for one env, ``[N]`` for
    ``ParallelEnv``, ...). The number of network evaluations is ``policy.nfe`` (the sampler's), settable
    at inference time; a network with an ``encode`` method (:class:`~dm1.nn.FlowVelocityNet`) encodes the
    observation once per chunk. Runs without gradient; call ``policy.eval()`` to switch off training-time
    augmentation.

    Args:
        velocity_net: a :class:`~dm1.nn.FlowVelocityNet` (or any network with ``in_keys``,
            ``obs_keys`` and ``action_shape``).
        sampler: a :class:`~dm1.samplers.FlowSampler` matching how the network was trained.
        action_key: output key. Defaults to ``"action"``.
        generator: optional ``torch.Generator`` for reproducible noise.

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
    ) -> None:
        super().__init__()
        self.velocity_net = velocity_net
        self.sampler = sampler
        self.action_shape = tuple(velocity_net.action_shape)
        self.in_keys = list(velocity_net.obs_keys)
        self.out_keys = [action_key]
        self.sampler.set_keys(action=action_key)
        self.generator = generator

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

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        missing = [k for k in self.in_keys if k not in tensordict.keys(include_nested=True)]
        if missing:
            raise KeyError(
                f"FlowPolicy: observation key(s) {missing} missing; input has {list(tensordict.keys())}"
            )
        batch_shape = tensordict.batch_size
        flat = tensordict.select(*self.in_keys).reshape(-1)
        if hasattr(self.velocity_net, "encode"):  # encode the observation once for all K evaluations
            flat = self.velocity_net.encode(flat)
        self.sampler(flat, self.velocity_net, action_shape=self.action_shape, generator=self.generator)
        action = flat.get(self.out_keys[0])
        tensordict.set(self.out_keys[0], action.reshape(*batch_shape, *self.action_shape))
        return tensordict
