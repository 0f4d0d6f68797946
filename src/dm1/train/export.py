"""Rebuild a trained policy from a training checkpoint (no dataset or training code needed)."""

from __future__ import annotations

import os

from dm1.nn import FlowPolicy, PolicySpec, build_policy, build_velocity_net
from dm1.normalize import MinMaxNormalizer
from dm1.train.checkpoint import CheckpointError, load_checkpoint

__all__ = ["TrainedPolicy", "load_trained_policy"]


class TrainedPolicy:
    """What a checkpoint holds for deployment: the policy, its spec, normaliser and training metadata."""

    def __init__(
        self, policy: FlowPolicy, spec: PolicySpec, normalizer: MinMaxNormalizer | None, extra: dict
    ):
        self.policy = policy
        self.spec = spec
        self.normalizer = normalizer
        self.extra = extra


def load_trained_policy(path: str | os.PathLike, use_ema: bool = True) -> TrainedPolicy:
    """The (EMA, by default) policy of a checkpoint written by :class:`~dm1.train.Trainer` with
    ``extra_state={"policy_spec": spec.to_dict(), "normalizer": normalizer.state(), ...}``."""
    state = load_checkpoint(path, required=("model", "ema", "extra"))
    extra = state["extra"]
    if "policy_spec" not in extra:
        raise CheckpointError(f"{path}: checkpoint has no 'policy_spec' in its extra state")
    spec = PolicySpec.from_dict(extra["policy_spec"])
    weights = state["ema"] if use_ema and state["ema"] is not None else state["model"]
    net = build_velocity_net(spec)
    try:
        net.load_state_dict(weights)
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not match the stored policy spec: {err}") from err
    normalizer = MinMaxNormalizer.from_state(extra["normalizer"]) if extra.get("normalizer") else None
    return TrainedPolicy(build_policy(spec, net).eval(), spec, normalizer, extra)
