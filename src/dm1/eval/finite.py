"""Evaluation stops at the first non-finite action: no success rate is computed over NaN or inf actions
(robosuite would clip or propagate them, and the episode would be counted as a plain failure)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["FiniteActions", "NonFiniteActionError"]


class NonFiniteActionError(RuntimeError):
    """The policy returned a NaN or infinite action; the message names where (env, episode, step)."""


class FiniteActions(TensorDictModuleBase):
    """Wraps a policy module; raises :class:`NonFiniteActionError` when a chunk it writes under its
    ``out_keys[0]`` has a NaN or inf entry.

    Args:
        policy: the wrapped module (``in_keys``/``out_keys`` are its own).
        where: called at the failure; returns where the rollout is (e.g. ``"env 0 (seed 1000), episode 3"``).
            The control step comes from the input's ``"step_count"`` (dm1's envs carry it).
    """

    def __init__(self, policy: TensorDictModuleBase, where: Callable[[], str] = lambda: "evaluation") -> None:
        super().__init__()
        self.policy = policy
        self.where = where
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.policy(tensordict)
        action = out.get(self.out_keys[0])
        if not bool(torch.isfinite(action).all()):
            step = tensordict.get("step_count", None)
            at = f"control step {int(step.reshape(-1)[0])}" if step is not None else "a policy call"
            bad = int((~torch.isfinite(action)).sum())
            raise NonFiniteActionError(
                f"{self.where()}: the policy returned {bad} non-finite value(s) in its action chunk "
                f"{tuple(action.shape)} at {at}; evaluation stopped (no success rate over NaN/inf actions)"
            )
        return out
