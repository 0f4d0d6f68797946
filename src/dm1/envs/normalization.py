"""A torchrl transform that puts a :class:`~dm1.data.normalize.MinMaxNormalizer` between policy and env.

Forward (env -> policy): ``"observation"`` is mapped to ``[-1, 1]`` with the dataset statistics.
Inverse (policy -> env): ``"action"`` is mapped back from ``[-1, 1]`` to robosuite's action units.
The policy-facing action spec is therefore ``Bounded(-1, 1)``; the observation spec becomes unbounded.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Unbounded
from torchrl.envs.transforms import Transform

from dm1.data.normalize import MinMaxNormalizer

__all__ = ["MinMaxTransform"]

_OBS, _ACTION = "observation", "action"


class MinMaxTransform(Transform):
    """Normalise ``"observation"`` and denormalise ``"action"`` with ``normalizer``.

    Args:
        normalizer: statistics for the keys ``"observation"`` (shape ``[obs_dim]``) and ``"action"``
            (shape ``[action_dim]``).
    """

    def __init__(self, normalizer: MinMaxNormalizer) -> None:
        missing = {_OBS, _ACTION} - set(normalizer.keys)
        if missing:
            raise ValueError(f"normalizer lacks statistics for {sorted(missing)}; it has {normalizer.keys}")
        super().__init__(in_keys=[_OBS], out_keys=[_OBS], in_keys_inv=[_ACTION], out_keys_inv=[_ACTION])
        self.normalizer = normalizer

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return self.normalizer.normalize_tensor(_OBS, observation)

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        return self.normalizer.denormalize_tensor(_ACTION, action)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        spec = observation_spec[_OBS]
        observation_spec[_OBS] = Unbounded(spec.shape, device=spec.device, dtype=spec.dtype)
        return observation_spec

    def transform_action_spec(self, action_spec):
        spec = action_spec[_ACTION]
        action_spec[_ACTION] = Bounded(-1.0, 1.0, spec.shape, device=spec.device, dtype=spec.dtype)
        return action_spec
