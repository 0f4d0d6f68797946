"""``PolicySpec``: the plain-data description of a dm1 policy network, and builders from it.

A spec is stored in every training checkpoint (``extra_state["policy_spec"]``) so that a saved policy
can be rebuilt, and evaluated in the setup it was trained for, without the training code or the
dataset: ``build_policy(PolicySpec.from_dict(d))``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from dm1.nn.image_encoder import ImageObsEncoder
from dm1.nn.mlp import ACTIVATIONS
from dm1.nn.obs_encoders import FlatObsEncoder, MLPObsEncoder
from dm1.nn.policy import FlowPolicy
from dm1.nn.velocity import FlowVelocityNet
from dm1.samplers import SAMPLERS

__all__ = ["PolicySpec", "build_policy", "build_velocity_net"]


#: fields added after checkpoints were written without them -> the value those checkpoints were trained with
_BEFORE_THE_FIELD = {"embed_activation": "mish"}


@dataclass(frozen=True)
class PolicySpec:
    """A policy's contract (what it reads, writes and was trained for) and its architecture, as plain
    values: stored once in every training checkpoint, and what the dataset, the env and evaluation are
    built from.

    Contract:
        chunk_len, action_dim: the action chunk ``[chunk_len, action_dim]`` (normalised to ``[-1, 1]``).
        obs_dim: low-dim features per observation step, the ``obs_keys`` concatenated in order (empty:
            not stated); obs_horizon: observation history length.
        cameras, image_size: image observations ``"<camera>_image"`` ``[obs_horizon, 3, size, size]``
            (no cameras: a low-dim policy).
        act_steps: actions executed per chunk before re-planning (``None``: the whole chunk).
        task: the dm1 task it was trained on (``None``: not stated); method: its label in results
            (e.g. ``"mf_disp"``).
        sampler: ``"meanflow"``, ``"shortcut"`` or ``"euler"`` (:data:`dm1.samplers.SAMPLERS`; how the
            network was trained); nfe: default number of function evaluations.

    Architecture:
        width, depth, activation, layer_norm: residual trunk (:class:`~dm1.nn.ResidualMLP`).
        interval, time_dim, time_hidden: time conditioning (:class:`~dm1.nn.FlowVelocityNet`).
        cond_hidden, cond_dim: low-dim condition encoder (``MLPObsEncoder``) sizes; ``cond_hidden=None``
            feeds the flattened observation to the trunk (``FlatObsEncoder``, no parameters).
        embed_activation: the activation of the time MLPs and of the low-dim condition MLP (``"silu"``,
            the default: a cheaper training step than DM1's ``"mish"``, ``docs/results.md``; a
            checkpoint written before the field existed is read as ``"mish"``).
        vit_embed, vit_depth, vit_heads, vit_stem, vit_stride, shift_pad: the image encoder
            (``ImageObsEncoder``, with ``cameras``; ``cond_dim`` is its output size; ``vit_stem`` and
            ``vit_stride`` are the ViT's first-convolution channels, ``None``: ``vit_embed``, and its
            second-convolution stride).
    """

    chunk_len: int
    action_dim: int
    obs_dim: int
    obs_horizon: int = 1
    obs_keys: tuple[str, ...] = ()
    cameras: tuple[str, ...] = ()
    image_size: int = 84
    act_steps: int | None = None
    task: str | None = None
    method: str | None = None
    sampler: str = "meanflow"
    nfe: int = 1
    width: int = 256
    depth: int = 3
    activation: str = "silu"
    layer_norm: bool = True
    interval: str = "length"
    time_dim: int = 64
    time_hidden: int | None = 128
    cond_hidden: int | None = 128
    cond_dim: int = 64
    embed_activation: str = "silu"
    vit_embed: int = 128
    vit_depth: int = 1
    vit_heads: int = 4
    vit_stem: int | None = None
    vit_stride: int = 2
    shift_pad: int = 4

    def __post_init__(self) -> None:
        for name in ("activation", "embed_activation"):
            if getattr(self, name) not in ACTIVATIONS:
                raise ValueError(
                    f"PolicySpec.{name} must be one of {sorted(ACTIVATIONS)}, got {getattr(self, name)!r}"
                )
        if self.sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {self.sampler!r}; choose from {sorted(SAMPLERS)}")
        for name in ("chunk_len", "action_dim", "obs_dim", "obs_horizon", "nfe", "image_size"):
            value, least = getattr(self, name), 0 if name == "obs_dim" and self.cameras else 1
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise ValueError(f"PolicySpec.{name} must be an integer >= {least}, got {value!r}")
        if self.act_steps is not None and not 1 <= self.act_steps <= self.chunk_len:
            raise ValueError(f"act_steps must be in [1, chunk_len={self.chunk_len}], got {self.act_steps}")
        object.__setattr__(self, "obs_keys", tuple(self.obs_keys))
        object.__setattr__(self, "cameras", tuple(self.cameras))

    @property
    def obs(self) -> str:
        """``"image"`` with cameras, else ``"low_dim"`` (:func:`dm1.envs.make_env`'s ``obs``)."""
        return "image" if self.cameras else "low_dim"

    def to_dict(self) -> dict:
        """Plain values (tuples as lists), for a checkpoint."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> PolicySpec:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown PolicySpec fields {unknown}; known: {sorted(known)}")
        return cls(**(_BEFORE_THE_FIELD | data))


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
            stem_channels=spec.vit_stem,
            patch_stride=spec.vit_stride,
            out_dim=spec.cond_dim,
            shift_pad=spec.shift_pad,
        )
    elif spec.cond_hidden is None:
        encoder = FlatObsEncoder(spec.obs_dim, spec.obs_horizon)
    else:
        encoder = MLPObsEncoder(
            spec.obs_dim, spec.obs_horizon, spec.cond_hidden, spec.cond_dim, activation=spec.embed_activation
        )
    return FlowVelocityNet(
        (spec.chunk_len, spec.action_dim),
        encoder,
        interval=spec.interval,
        time_dim=spec.time_dim,
        time_hidden=spec.time_hidden,
        time_activation=spec.embed_activation,
        width=spec.width,
        depth=spec.depth,
        activation=spec.activation,
        layer_norm=spec.layer_norm,
    )


def build_policy(spec: PolicySpec, net: FlowVelocityNet | None = None) -> FlowPolicy:
    """A ``FlowPolicy`` over ``net`` (default: a fresh ``build_velocity_net(spec)``) with ``spec``'s sampler."""
    return FlowPolicy(net if net is not None else build_velocity_net(spec), SAMPLERS[spec.sampler](spec.nfe))
