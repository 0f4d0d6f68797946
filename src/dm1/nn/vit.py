"""Small Vision Transformer encoder and random-shift augmentation for camera observations."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from dm1.nn.pixel_conv import PixelConv2d
from dm1.utils.checks import check_range

__all__ = ["RandomShift", "ViTEncoder"]


class RandomShift(nn.Module):
    """Random translation by up to ``pad`` pixels (replicate padding, then a random crop), per image.

    Active only in training mode; the identity in eval mode. Input/output ``[N, C, H, W]`` of any dtype:
    shift uint8 frames before converting them (a quarter of the bytes to move). Each image's offsets
    ``[N, 2]`` (row, column, each in ``[0, 2 * pad]``) are one draw of torch's CPU generator (whatever
    the images' device); the crops are views of the padded batch stacked in one copy.
    """

    def __init__(self, pad: int = 4) -> None:
        super().__init__()
        check_range("pad", pad, low=0)
        self.pad = pad

    def forward(self, images: Tensor) -> Tensor:
        if not self.training or self.pad == 0:
            return images
        n, _, h, w = images.shape
        padded = F.pad(images, (self.pad,) * 4, mode="replicate")
        offsets = torch.randint(0, 2 * self.pad + 1, (n, 2)).tolist()  # on the CPU: no device sync
        return torch.stack(
            [padded[i, :, row : row + h, col : col + w] for i, (row, col) in enumerate(offsets)]
        )


class _Attention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"embed dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        # Under forward-mode AD callers select the math SDPA backend (see dm1.losses.meanflow).
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class _Block(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = _Attention(dim, heads)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_ratio * dim), nn.GELU(), nn.Linear(mlp_ratio * dim, dim))

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class ViTEncoder(nn.Module):
    """Conv patchify (kernel 8 stride 4 to ``stem_channels``, then kernel 3 stride ``patch_stride`` to
    ``embed_dim``), learned positions, transformer blocks.

    ``[N, 3, S, S]`` images (uint8 in ``[0, 255]`` or float in ``[0, 1]``) -> tokens ``[N, P, embed_dim]``
    with ``P = (((S - 8) // 4 + 1 - 3) // patch_stride + 1)^2``: at 84x84, 81 patches with
    ``patch_stride=2``, 36 with 3 (121 / 49 at 96x96). Pixels are mapped to ``[-0.5, 0.5]`` inside the first convolution
    (:class:`~dm1.nn.PixelConv2d`).

    Args:
        image_size: side ``S`` of the square input (>= 16). Defaults to ``84``.
        embed_dim: token size. Defaults to ``128``.
        depth: transformer blocks. Defaults to ``1``.
        heads: attention heads. Defaults to ``4``.
        mlp_ratio: MLP expansion. Defaults to ``2``.
        stem_channels: channels of the first convolution (``None``: ``embed_dim``). Defaults to ``None``.
        patch_stride: stride of the second convolution. Defaults to ``2``.
    """

    def __init__(
        self,
        image_size: int = 84,
        embed_dim: int = 128,
        depth: int = 1,
        heads: int = 4,
        mlp_ratio: int = 2,
        stem_channels: int | None = None,
        patch_stride: int = 2,
    ) -> None:
        super().__init__()
        check_range("image_size", image_size, low=16)
        check_range("patch_stride", patch_stride, low=1)
        stem = embed_dim if stem_channels is None else stem_channels
        self.image_size = image_size
        self.patchify = nn.Sequential(
            PixelConv2d(3, stem, 8, stride=4), nn.GELU(), nn.Conv2d(stem, embed_dim, 3, stride=patch_stride)
        )
        side = ((image_size - 8) // 4 + 1 - 3) // patch_stride + 1
        self.num_patches = side * side
        self.embed_dim = embed_dim
        self.position = nn.Parameter(torch.randn(1, self.num_patches, embed_dim) * 0.02)
        self.blocks = nn.Sequential(*(_Block(embed_dim, heads, mlp_ratio) for _ in range(depth)))
        self.norm = nn.LayerNorm(embed_dim)

    def forward(self, images: Tensor) -> Tensor:
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[-2:] != (self.image_size,) * 2:
            raise ValueError(
                f"ViTEncoder expects images [N, 3, {self.image_size}, {self.image_size}], got {tuple(images.shape)}"
            )
        tokens = self.patchify(images).flatten(2).transpose(1, 2)
        return self.norm(self.blocks(tokens + self.position))
