"""Training-time observation noise: Gaussian noise on the normalised low-dim observations of a batch."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from dm1.utils.checks import check_range

__all__ = ["ObservationNoise"]


class ObservationNoise:
    """``observation <- observation + std * N(0, I)`` on a training batch; TensorDict in, TensorDict out.

    The observations are min-max normalised to ``[-1, 1]``, so ``std`` is in units of half a feature's
    range in the demonstrations (``0.01``: 0.5% of the range). Only the low-dim key is touched; images,
    actions and masks pass through.

    Args:
        std: noise standard deviation, finite and >= 0 (``0``: the batch is returned unchanged).
        generator: where the noise is drawn from, on the batch's device (``None``: torch's default
            generator of that device, which :class:`~dm1.train.Trainer` checkpoints, CUDA's included).
        key: the observation key. Defaults to ``"observation"``.
    """

    def __init__(self, std: float, generator: torch.Generator | None = None, key: NestedKey = "observation"):
        check_range("ObservationNoise std", std, low=0, finite=True)
        self.std = std
        self.generator = generator
        self.key = key

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.std == 0:
            return batch
        observation = batch.get(self.key, None)
        if observation is None:
            raise KeyError(
                f"ObservationNoise: the batch has no key {self.key!r} (keys: {list(batch.keys())})"
            )
        noise = torch.randn(
            observation.shape, generator=self.generator, device=observation.device, dtype=observation.dtype
        )
        batch.set(self.key, observation + self.std * noise)
        return batch

    def __repr__(self) -> str:
        return f"ObservationNoise(std={self.std}, key={self.key!r})"
