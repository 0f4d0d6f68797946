"""``VelocityNetConfig``: the architecture of a dm1 velocity network, as plain values.

It is the recipe's ``policy`` part (each field a command-line flag) and the ``net`` of every
:class:`~dm1.nn.PolicySpec`, from which :func:`~dm1.nn.build_velocity_net` builds the network.
"""

from __future__ import annotations

from dataclasses import dataclass

from dm1.nn.conditioned import INTERVALS
from dm1.nn.image_encoder import IMAGE_BACKBONES
from dm1.nn.mlp import ACTIVATIONS
from dm1.utils.checks import check_range
from dm1.utils.dataclass_flags import flag_field

__all__ = ["ARCHITECTURES", "RENAMED_FIELDS", "VelocityNetConfig", "with_current_names"]

#: ``VelocityNetConfig.architecture`` -> what it builds
ARCHITECTURES = {"mlp": "FlowVelocityNet (residual MLP trunk)", "unet": "ConditionalUnet1D (temporal U-Net)"}

#: fields under the names that checkpoints written before 2026-12-25 store -> their names now
RENAMED_FIELDS = {"vit_embed": "image_embed"}


def with_current_names(fields: dict) -> dict:
    """``fields`` (a stored spec or recipe) with :data:`RENAMED_FIELDS` under their current names."""
    return {RENAMED_FIELDS.get(k, k): v for k, v in fields.items()}


#: the sizes that must be integers >= 1 (``None`` where the field allows it)
_POSITIVE = (
    "width",
    "depth",
    "time_dim",
    "time_hidden",
    "cond_hidden",
    "cond_dim",
    "image_embed",
    "vit_depth",
    "vit_heads",
    "vit_stem",
    "vit_stride",
    "unet_kernel",
    "unet_groups",
)


@dataclass(frozen=True)
class VelocityNetConfig:
    """A velocity network ``u(z, r, t | obs)``:

    - trunk, ``architecture="mlp"`` (:class:`~dm1.nn.FlowVelocityNet`): :class:`~dm1.nn.ResidualMLP` of
      ``depth`` residual blocks of ``width``, ``activation``, pre-``layer_norm``; ``"unet"``
      (:class:`~dm1.nn.ConditionalUnet1D`): Chi et al.'s temporal U-Net with ``unet_dims`` channels per
      level, kernel ``unet_kernel``, GroupNorm of ``unet_groups`` groups (``width``, ``depth``,
      ``activation`` and ``layer_norm`` do not apply to it);
    - time conditioning: ``time_dim`` sinusoidal features of ``time_scale * t`` and of the ``interval``
      input (``"length"``: ``t - r``; ``"start"``: ``r``), each through an MLP of ``time_hidden``
      (``None``: the features alone) with ``embed_activation``;
    - low-dim observations: an MLP ``cond_hidden`` -> ``cond_dim`` with ``embed_activation``
      (``cond_hidden=None``: the flattened observation, no parameters);
    - images (:class:`~dm1.nn.ImageObsEncoder`): per camera an ``image_backbone``, a ViT of
      ``image_embed``-wide tokens, ``vit_depth`` blocks of ``vit_heads`` heads, a first convolution of
      ``vit_stem`` channels (``None``: ``image_embed``), a second of stride ``vit_stride``; or a CNN
      (:class:`~dm1.nn.ConvEncoder`) whose last convolution has ``image_embed`` channels (the ``vit_*``
      size fields other than ``image_embed`` do not apply to it); random-shift augmentation of
      ``shift_pad`` pixels; its output is ``cond_dim`` wide.

    ``embed_activation`` defaults to ``"silu"`` (a cheaper step than DM1's ``"mish"`` at equal success,
    ``docs/results.md``); a checkpoint written before the field existed is read as ``"mish"``.
    """

    architecture: str = flag_field("mlp", "the velocity net's trunk", choices=tuple(ARCHITECTURES))
    width: int = flag_field(256, "width of the velocity net's residual trunk")
    depth: int = flag_field(3, "residual blocks of the trunk")
    activation: str = flag_field("silu", "the trunk's activation", choices=tuple(ACTIVATIONS))
    layer_norm: bool = flag_field(True, "pre-LayerNorm in the residual blocks")
    interval: str = flag_field("length", "second time input: t - r (length) or r (start)", choices=INTERVALS)
    time_dim: int = flag_field(64, "sinusoidal time features per time input")
    time_scale: float = flag_field(1.0, "factor on the times before their sinusoidal features")
    time_hidden: int | None = flag_field(128, "hidden width of the time MLPs (none: the features alone)")
    cond_hidden: int | None = flag_field(
        128, "hidden width of the low-dim observation MLP (none: the flat observation)"
    )
    cond_dim: int = flag_field(64, "width of the observation embedding (cond_embed)")
    embed_activation: str = flag_field(
        "silu", "activation of the time and observation MLPs", choices=tuple(ACTIVATIONS)
    )
    image_backbone: str = flag_field("vit", "each camera's image network", choices=IMAGE_BACKBONES)
    image_embed: int = flag_field(
        128, "each camera's image embedding width: the ViT's tokens, the CNN's last convolution's channels"
    )
    vit_depth: int = flag_field(1, "ViT transformer blocks")
    vit_heads: int = flag_field(4, "ViT attention heads")
    vit_stem: int | None = flag_field(None, "channels of the ViT's first convolution (none: image_embed)")
    vit_stride: int = flag_field(2, "stride of the ViT's second convolution")
    shift_pad: int = flag_field(4, "random-shift augmentation of camera images, in pixels (0: none)")
    unet_dims: tuple[int, ...] = flag_field((64, 128, 256), "the U-Net's channels per level")
    unet_kernel: int = flag_field(5, "the U-Net's temporal convolution width (odd)")
    unet_groups: int = flag_field(8, "the U-Net's GroupNorm groups (divide every level's channels)")

    def __post_init__(self) -> None:
        for name in ("activation", "embed_activation"):
            if getattr(self, name) not in ACTIVATIONS:
                raise ValueError(f"{name} must be one of {sorted(ACTIVATIONS)}, got {getattr(self, name)!r}")
        if self.image_backbone not in IMAGE_BACKBONES:
            raise ValueError(
                f"image_backbone must be one of {list(IMAGE_BACKBONES)}, got {self.image_backbone!r}"
            )
        if self.interval not in INTERVALS:
            raise ValueError(f"interval must be one of {list(INTERVALS)}, got {self.interval!r}")
        for name in _POSITIVE:
            value = getattr(self, name)
            if value is not None:
                check_range(name, value, low=1, integer=True)
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"architecture must be one of {list(ARCHITECTURES)}, got {self.architecture!r}")
        object.__setattr__(self, "unet_dims", tuple(self.unet_dims))
        if not self.unet_dims or any(
            not isinstance(d, int) or isinstance(d, bool) or d < 1 or d % self.unet_groups
            for d in self.unet_dims
        ):
            raise ValueError(
                f"unet_dims must be one or more channel counts divisible by unet_groups={self.unet_groups}, "
                f"got {self.unet_dims}"
            )
        if self.unet_kernel % 2 == 0:
            raise ValueError(f"unet_kernel must be odd, got {self.unet_kernel}")
        check_range("time_scale", self.time_scale, low=0, low_inclusive=False, finite=True)
        check_range("shift_pad", self.shift_pad, low=0, integer=True)
