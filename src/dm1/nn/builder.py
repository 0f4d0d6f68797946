"""``PolicySpec``: the plain-data description of a dm1 policy network, and builders from it.

A spec is stored in every training checkpoint (``extra_state["policy_spec"]``) so that a saved policy
can be rebuilt without the training code or the dataset: ``build_policy(PolicySpec.from_dict(d))``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from dm1.nn.image_encoder import ImageObsEncoder
from dm1.nn.obs_encoders import FlatObsEncoder, MLPObsEncoder
from dm1.nn.policy import FlowPolicy
from dm1.nn.velocity import FlowVelocityNet
from dm1.samplers import SAMPLERS

__all__ = ["PolicySpec", "build_policy", "build_velocity_net"]


@dataclass
class PolicySpec:
    """Architecture and sampler of a policy (every field a plain value).

    Attributes:
        horizon, action_dim: action chunk shape.
        obs_dim: low-dim features per observation step; obs_horizon: history length.
        sampler: ``"meanflow"``, ``"shortcut"`` or ``"euler"`` (how the network was trained).
        steps: default NFE.
        width, depth, activation, layer_norm: residual trunk (:class:`~dm1.nn.ResidualMLP`).
        interval, time_dim, time_hidden: time conditioning (:class:`~dm1.nn.FlowVelocityNet`).
        cond_hidden, cond_dim: low-dim condition encoder (``MLPObsEncoder``) sizes; ``cond_hidden=None``
            feeds the flattened observation to the trunk (``FlatObsEncoder``, no parameters).
        cameras: camera names; non-empty selects ``ImageObsEncoder`` (with ``image_size``, ``vit_embed``,
            ``vit_depth``, ``vit_heads``, ``shift_pad``; ``cond_dim`` is its output size).
    """

    horizon: int
    action_dim: int
    obs_dim: int
    obs_horizon: int = 1
    sampler: str = "meanflow"
    steps: int = 1
    width: int = 256
    depth: int = 3
    activation: str = "silu"
    layer_norm: bool = True
    interval: str = "length"
    time_dim: int = 64
    time_hidden: int | None = 128
    cond_hidden: int | None = 128
    cond_dim: int = 64
    cameras: list[str] = field(default_factory=list)
    image_size: int = 84
    vit_embed: int = 128
    vit_depth: int = 1
    vit_heads: int = 4
    shift_pad: int = 4

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {self.sampler!r}; choose from {sorted(SAMPLERS)}")
        self.cameras = list(self.cameras)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> PolicySpec:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown PolicySpec fields {unknown}; known: {sorted(known)}")
        return cls(**data)


def build_velocity_net(spec: PolicySpec) -> FlowVelocityNet:
    """The ``FlowVelocityNet`` described by ``spec`` (fresh weights)."""
    if spec.cameras:
        encoder = ImageObsEncoder(
            spec.cameras,
            spec.obs_dim,
            obs_horizon=spec.obs_horizon,
            image_size=spec.image_size,
            embed_dim=spec.vit_embed,
            depth=spec.vit_depth,
            heads=spec.vit_heads,
            out_dim=spec.cond_dim,
            shift_pad=spec.shift_pad,
        )
    elif spec.cond_hidden is None:
        encoder = FlatObsEncoder(spec.obs_dim, spec.obs_horizon)
    else:
        encoder = MLPObsEncoder(spec.obs_dim, spec.obs_horizon, spec.cond_hidden, spec.cond_dim)
    return FlowVelocityNet(
        (spec.horizon, spec.action_dim),
        encoder,
        interval=spec.interval,
        time_dim=spec.time_dim,
        time_hidden=spec.time_hidden,
        width=spec.width,
        depth=spec.depth,
        activation=spec.activation,
        layer_norm=spec.layer_norm,
    )


def build_policy(spec: PolicySpec, net: FlowVelocityNet | None = None) -> FlowPolicy:
    """A ``FlowPolicy`` over ``net`` (default: a fresh ``build_velocity_net(spec)``) with ``spec``'s sampler."""
    return FlowPolicy(
        net if net is not None else build_velocity_net(spec), SAMPLERS[spec.sampler](spec.steps)
    )
