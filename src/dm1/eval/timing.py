"""Wall-clock timing of a policy's forward calls."""

from __future__ import annotations

import time

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["TimedPolicy"]


class TimedPolicy(TensorDictModuleBase):
    """Wraps a TensorDict module and records the duration of each forward call in :attr:`durations`
    (seconds, ``time.perf_counter``)."""

    def __init__(self, policy: TensorDictModuleBase) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys
        self.durations: list[float] = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        start = time.perf_counter()
        out = self.policy(tensordict)
        self.durations.append(time.perf_counter() - start)
        return out
