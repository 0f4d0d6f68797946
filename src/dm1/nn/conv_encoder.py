"""``ConvEncoder``: a small convolutional image backbone (the alternative to the ViT) for camera observations."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dm1.nn.pixel_conv import PixelConv2d

__all__ = ["ConvEncoder"]


class ConvEncoder(nn.Module):
    """Three convolutions, each followed by a ReLU: 32 channels of kernel 8 stride 4, 64 of kernel 4
    stride 2, ``embed_dim`` of kernel 3 stride 1 (the Atari DQN encoder's shape).

    ``[N, 3, S, S]`` images (uint8 in ``[0, 255]`` or float in ``[0, 1]``) -> tokens ``[N, P, embed_dim]``,
    one per cell of the last feature map, row-major: ``P = (((S - 8) // 4 + 1 - 4) // 2 + 1 - 2)^2``, 49 at
    84x84. Pixels are mapped to ``[-0.5, 0.5]`` inside the first convolution (:class:`~dm1.nn.PixelConv2d`). The same interface as :class:`~dm1.nn.ViTEncoder`
    (``num_patches``, ``embed_dim``), so that :class:`~dm1.nn.ImageObsEncoder`'s readout serves both.

    Args:
        image_size: side ``S`` of the square input (>= 36). Defaults to ``84``.
        embed_dim: channels of the last convolution (the token size). Defaults to ``64``.
    """

    def __init__(self, image_size: int = 84, embed_dim: int = 64) -> None:
        super().__init__()
        if image_size < 36:
            raise ValueError(f"ConvEncoder needs image_size >= 36, got {image_size}")
        self.image_size = image_size
        self.embed_dim = embed_dim
        self.conv = nn.Sequential(
            PixelConv2d(3, 32, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, embed_dim, 3),
            nn.ReLU(),
        )
        side = ((image_size - 8) // 4 + 1 - 4) // 2 + 1 - 2
        self.num_patches = side * side

    def forward(self, images: Tensor) -> Tensor:
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[-2:] != (self.image_size,) * 2:
            raise ValueError(
                f"ConvEncoder expects images [N, 3, {self.image_size}, {self.image_size}], got {tuple(images.shape)}"
            )
        # channels-last: oneDNN's preferred layout here (6% off the encoder's step), and the tokens come
        # out contiguous
        return self.conv(images.contiguous(memory_format=torch.channels_last)).flatten(2).transpose(1, 2)
