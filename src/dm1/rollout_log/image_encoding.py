"""Validate camera frames and compress them to PNG or JPEG bytes for ``foxglove.CompressedImage``.

Frames are ``(H, W, 3)`` ``uint8`` RGB arrays, row 0 at the top of the picture (the OpenCV convention;
robosuite's default OpenGL frames are upside down and need ``frame[::-1]`` first). PNG is lossless; JPEG
is smaller and lossy.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

__all__ = ["IMAGE_FORMATS", "encode_image", "validate_image"]

IMAGE_FORMATS = ("png", "jpeg")
_JPEG_QUALITY = 90


def validate_image(camera: str, image: object) -> np.ndarray:
    """Return ``image`` as an ``(H, W, 3)`` ``uint8`` array, or raise naming ``camera``.

    Raises:
        TypeError: not a numpy array, or dtype is not ``uint8``.
        ValueError: shape is not ``(H, W, 3)`` with ``H, W >= 1``.
    """
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image for camera {camera!r} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise TypeError(f"image for camera {camera!r} must have dtype uint8, got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image for camera {camera!r} must have shape (H, W, 3), got {image.shape}")
    return image


def encode_image(image: np.ndarray, image_format: str) -> bytes:
    """Compress a validated ``(H, W, 3)`` ``uint8`` RGB frame to ``png`` or ``jpeg`` bytes."""
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    buffer = io.BytesIO()
    picture = Image.fromarray(np.ascontiguousarray(image))
    if image_format == "png":
        picture.save(buffer, format="PNG")
    else:
        picture.save(buffer, format="JPEG", quality=_JPEG_QUALITY)
    return buffer.getvalue()
