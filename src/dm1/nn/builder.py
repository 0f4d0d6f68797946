"""``PolicySpec``: the plain-data description of a dm1 policy (its contract and its ``net``), and
builders from it.

A spec is stored in every training checkpoint (``extra_state["policy_spec"]``) so that a saved policy
can be rebuilt, and evaluated in the setup it was trained for, without the training code or the
dataset: ``build_policy(PolicySpec.from_dict(d))``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from dm1.nn.conditioned import ConditionedNet
from dm1.nn.image_encoder import ImageObsEncoder
from dm1.nn.net_config import VelocityNetConfig, with_current_names
from dm1.nn.obs_encoders import FlatObsEncoder, MLPObsEncoder
from dm1.nn.policy import FlowPolicy
from dm1.nn.unet import ConditionalUnet1D
from dm1.nn.velocity import FlowVelocityNet
from dm1.samplers import SAMPLERS
from dm1.utils.checks import check_range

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
        sampler: ``"meanflow"``, ``"shortcut"``, ``"euler"``, ``"ddpm"`` or ``"ddim"``
            (:data:`dm1.samplers.SAMPLERS`; how the network was trained); sampler_options: its keyword
            arguments (a diffusion sampler's schedule, :meth:`~dm1.losses.FlowLoss.sampler_options`);
            nfe: default number of function evaluations.

    Architecture:
        net: the velocity network (:class:`~dm1.nn.VelocityNetConfig`), what
            :func:`build_velocity_net` builds; stored flat beside the contract (:meth:`to_dict`).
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
    sampler_options: dict = field(default_factory=dict)
    nfe: int = 1
    net: VelocityNetConfig = field(default_factory=VelocityNetConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.net, VelocityNetConfig):
            raise TypeError(f"PolicySpec.net must be a VelocityNetConfig, got {type(self.net).__name__}")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {self.sampler!r}; choose from {sorted(SAMPLERS)}")
        for name in ("chunk_len", "action_dim", "obs_dim", "obs_horizon", "nfe", "image_size"):
            least = 0 if name == "obs_dim" and self.cameras else 1
            check_range(f"PolicySpec.{name}", getattr(self, name), low=least, integer=True)
        if self.act_steps is not None:
            check_range("act_steps", self.act_steps, low=1, high=self.chunk_len, high_name="chunk_len")
        object.__setattr__(self, "obs_keys", tuple(self.obs_keys))
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "sampler_options", dict(self.sampler_options))

    @property
    def obs(self) -> str:
        """``"image"`` with cameras, else ``"low_dim"`` (:func:`dm1.envs.make_env`'s ``obs``)."""
        return "image" if self.cameras else "low_dim"

    def to_dict(self) -> dict:
        """Plain values (tuples as lists), for a checkpoint: the contract and the ``net`` fields in one
        flat dict (their names are distinct), as checkpoints have always stored a spec."""
        flat = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "net"} | asdict(self.net)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in flat.items()}

    @classmethod
    def from_dict(cls, data: dict) -> PolicySpec:
        """The spec of a :meth:`to_dict` dict (``ValueError`` naming unknown keys)."""
        data = with_current_names(data)
        contract = {f.name for f in fields(cls)} - {"net"}
        architecture = {f.name for f in fields(VelocityNetConfig)}
        unknown = sorted(set(data) - contract - architecture)
        if unknown:
            raise ValueError(f"unknown PolicySpec fields {unknown}; known: {sorted(contract | architecture)}")
        net = VelocityNetConfig(**(_BEFORE_THE_FIELD | {k: v for k, v in data.items() if k in architecture}))
        return cls(**{k: v for k, v in data.items() if k in contract}, net=net)


def build_velocity_net(spec: PolicySpec) -> ConditionedNet:
    """The velocity network described by ``spec`` (its contract's shapes, its ``net``; fresh weights): a
    :class:`~dm1.nn.FlowVelocityNet` or, with ``net.architecture="unet"``, a
    :class:`~dm1.nn.ConditionalUnet1D`."""
    net = spec.net
    if spec.cameras:
        encoder = ImageObsEncoder(
            spec.cameras,
            spec.obs_dim,
            obs_horizon=spec.obs_horizon,
            image_size=spec.image_size,
            backbone=net.image_backbone,
            embed_dim=net.image_embed,
            depth=net.vit_depth,
            heads=net.vit_heads,
            stem_channels=net.vit_stem,
            patch_stride=net.vit_stride,
            out_dim=net.cond_dim,
            shift_pad=net.shift_pad,
        )
    elif net.cond_hidden is None:
        encoder = FlatObsEncoder(spec.obs_dim, spec.obs_horizon)
    else:
        encoder = MLPObsEncoder(
            spec.obs_dim, spec.obs_horizon, net.cond_hidden, net.cond_dim, activation=net.embed_activation
        )
    time = {
        "interval": net.interval,
        "time_dim": net.time_dim,
        "time_hidden": net.time_hidden,
        "time_activation": net.embed_activation,
        "time_scale": net.time_scale,
    }
    if net.architecture == "unet":
        return ConditionalUnet1D(
            (spec.chunk_len, spec.action_dim),
            encoder,
            down_dims=net.unet_dims,
            kernel_size=net.unet_kernel,
            groups=net.unet_groups,
            **time,
        )
    return FlowVelocityNet(
        (spec.chunk_len, spec.action_dim),
        encoder,
        **time,
        width=net.width,
        depth=net.depth,
        activation=net.activation,
        layer_norm=net.layer_norm,
    )


def build_policy(spec: PolicySpec, net: ConditionedNet | None = None) -> FlowPolicy:
    """A ``FlowPolicy`` over ``net`` (default: a fresh ``build_velocity_net(spec)``) with ``spec``'s sampler."""
    sampler = SAMPLERS[spec.sampler](spec.nfe, **spec.sampler_options)
    return FlowPolicy(net if net is not None else build_velocity_net(spec), sampler)
