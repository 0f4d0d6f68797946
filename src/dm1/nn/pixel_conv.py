"""``PixelConv2d``: an image backbone's first convolution, taking the camera's pixels as they are stored."""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["PixelConv2d"]


class PixelConv2d(nn.Conv2d):
    """``conv(p - 0.5)`` of pixels ``p`` in ``[0, 1]``, fed uint8 frames in ``[0, 255]`` or float ones in ``[0, 1]``.

    The pixel map (``/ 255`` for uint8, then ``- 0.5``) is folded into the convolution: weights scaled by
    ``1 / 255`` and the bias moved by ``-0.5 * sum(weight)``, so a batch of frames is converted once
    (uint8 -> float) and never rescaled or shifted elementwise. The same function and gradients as the
    unfolded form (to float rounding; ``tests/test_nn.py``) and the same parameters as an ``nn.Conv2d``
    (``weight``, ``bias``: checkpoints load either way). Unpadded only (a padded border would see the
    shift), with a bias.

    ``[N, C, H, W]`` -> ``[N, out_channels, H', W']``.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1) -> None:
        super().__init__(in_channels, out_channels, kernel_size, stride=stride)

    def forward(self, images: Tensor) -> Tensor:
        scale = 1.0 / 255.0 if images.dtype == torch.uint8 else 1.0
        weight = self.weight * scale
        bias = self.bias - 0.5 * self.weight.sum(dim=(1, 2, 3))
        return self._conv_forward(images.to(weight.dtype), weight, bias)
