"""``ImageObsEncoder``: cameras (a ViT or CNN each) + proprioception fused into one condition vector."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from dm1.nn.conv_encoder import ConvEncoder
from dm1.nn.vit import RandomShift, ViTEncoder

__all__ = ["IMAGE_BACKBONES", "ImageObsEncoder"]

#: the per-camera image networks: the submodule name they are registered under is the backbone's name
IMAGE_BACKBONES = ("vit", "cnn")


class ImageObsEncoder(nn.Module):
    """``(observation [B, T, D], <cam>_image [B, T, 3, S, S] ...) -> [B, out_dim]``.

    Each camera has its own backbone, a :class:`ViTEncoder` (``"vit"``) or a :class:`ConvEncoder`
    (``"cnn"``), registered as ``vit.<camera>`` / ``cnn.<camera>``; its tokens are projected to ``spatial_dim`` per patch,
    flattened and mapped to ``camera_dim`` (a learned spatial readout). Camera features of all history
    steps are concatenated with the flattened proprioception and fused by an MLP. Random-shift
    augmentation (``shift_pad`` pixels, :class:`RandomShift`, on the frames as they come: uint8 stays
    uint8 until the backbone's first convolution) is applied in training mode only. It makes the encoder
    stochastic, which MeanFlow's default ``jvp="split"`` handles inside a :class:`~dm1.nn.FlowVelocityNet`
    (the condition has zero tangent and ``du/dt`` comes from the one forward pass); a velocity net of
    your own that runs the encoder inside its JVP needs ``jvp="fused"``.

    Args:
        cameras: camera names; keys are ``<camera>_image``.
        proprio_dim: low-dim features per step (``observation``); 0 for images only.
        obs_horizon: history length ``T``. Defaults to ``1``.
        image_size: square image side. Defaults to ``84``.
        backbone: one of :data:`IMAGE_BACKBONES`. Defaults to ``"vit"``.
        embed_dim: token size (the CNN: its last convolution's channels). Defaults to ``128``.
        depth, heads: ViT size. Defaults to ``1``, ``4``.
        stem_channels, patch_stride: the ViT's patchify convolutions (:class:`ViTEncoder`). Defaults to
            ``None`` (``embed_dim``), ``2``.
        spatial_dim: per-patch readout size. Defaults to ``8``.
        camera_dim: feature size per camera and step. Defaults to ``128``.
        out_dim: condition size. Defaults to ``128``.
        shift_pad: random-shift padding; 0 disables. Defaults to ``4``.
    """

    def __init__(
        self,
        cameras: Sequence[str],
        proprio_dim: int,
        *,
        obs_horizon: int = 1,
        image_size: int = 84,
        backbone: str = "vit",
        embed_dim: int = 128,
        depth: int = 1,
        heads: int = 4,
        stem_channels: int | None = None,
        patch_stride: int = 2,
        spatial_dim: int = 8,
        camera_dim: int = 128,
        out_dim: int = 128,
        shift_pad: int = 4,
    ) -> None:
        super().__init__()
        if not cameras:
            raise ValueError("ImageObsEncoder needs at least one camera")
        if backbone not in IMAGE_BACKBONES:
            raise ValueError(f"backbone must be one of {list(IMAGE_BACKBONES)}, got {backbone!r}")
        self.cameras = list(cameras)
        self.proprio_dim = proprio_dim
        self.obs_horizon = obs_horizon
        self.in_keys = (["observation"] if proprio_dim else []) + [f"{c}_image" for c in self.cameras]
        self.out_dim = out_dim
        self.augment = RandomShift(shift_pad)
        self.backbone = backbone

        def network(camera: str) -> nn.Module:
            if backbone == "cnn":
                return ConvEncoder(image_size, embed_dim)
            return ViTEncoder(
                image_size, embed_dim, depth, heads, stem_channels=stem_channels, patch_stride=patch_stride
            )

        self.add_module(backbone, nn.ModuleDict({c: network(c) for c in self.cameras}))
        patches = next(iter(self.backbones.values())).num_patches
        self.readout = nn.ModuleDict(
            {
                c: nn.Sequential(
                    nn.Linear(embed_dim, spatial_dim),
                    nn.Flatten(1),
                    nn.Linear(patches * spatial_dim, camera_dim),
                )
                for c in self.cameras
            }
        )
        fused_in = obs_horizon * (proprio_dim + camera_dim * len(self.cameras))
        self.fuse = nn.Sequential(nn.Linear(fused_in, out_dim), nn.Mish(), nn.Linear(out_dim, out_dim))

    @property
    def backbones(self) -> nn.ModuleDict:
        """camera -> its image network."""
        return getattr(self, self.backbone)

    def forward(self, *inputs: Tensor) -> Tensor:
        if len(inputs) != len(self.in_keys):
            raise ValueError(f"ImageObsEncoder expects inputs for {self.in_keys}, got {len(inputs)} tensors")
        parts = []
        if self.proprio_dim:
            proprio, images = inputs[0], inputs[1:]
            parts.append(proprio.flatten(1))
        else:
            images = inputs
        for camera, frames in zip(self.cameras, images, strict=True):
            if frames.ndim != 5 or frames.shape[1] != self.obs_horizon:
                raise ValueError(
                    f"{camera}_image must be [B, {self.obs_horizon}, 3, S, S], got {tuple(frames.shape)}"
                )
            b = frames.shape[0]
            flat = self.augment(frames.flatten(0, 1))  # uint8 frames are converted by the backbone
            parts.append(self.readout[camera](self.backbones[camera](flat)).reshape(b, -1))
        return self.fuse(torch.cat(parts, dim=-1))
