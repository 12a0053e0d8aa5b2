"""The one image preprocessing every reader shares.

DroNet's recipe, stated for a 200x200 model input: decode, convert to
grayscale, resize to 320x240, crop the bottom-centre 200x200, scale to [0, 1].
Here the last step is left to batch time (:func:`dfl.data.to_float`) so that
frames stay ``uint8`` in memory and in the cache.

For other input sizes the 320x240 resize is scaled by ``max(H, W) / 200``
before cropping, so a 64x64 input sees the same bottom-centre field of view
as a 200x200 one, only at lower resolution (64x64 is cropped from a 102x77
resize). At 200x200 this is exactly DroNet's recipe.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

# cv2 is imported where an image is decoded or resized, not here: a silo whose frames come from the decode
# cache never needs it, and importing it costs every silo process time and memory before its first round.

# DroNet's geometry: everything is resized to this, then cropped to 200x200.
BASE_RESIZE_WH = (320, 240)
BASE_CROP = 200

_JPEG_START = b"\xff\xd8"
_JPEG_END = b"\xff\xd9"
_PNG_START = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"


class CorruptImageError(Exception):
    """An image file that cannot be decoded completely (the message says why)."""


def normalise_size(size: int | tuple[int, int]) -> tuple[int, int]:
    """Return the model input size as ``(H, W)``; an int means a square."""
    if isinstance(size, int):
        return (size, size)
    height, width = size
    return (int(height), int(width))


def resize_shape(size: tuple[int, int]) -> tuple[int, int]:
    """Return ``(width, height)`` of the resize that precedes the crop for ``size``."""
    scale = max(size) / BASE_CROP
    return (round(BASE_RESIZE_WH[0] * scale), round(BASE_RESIZE_WH[1] * scale))


def check_complete(data: bytes) -> None:
    """Raise :class:`CorruptImageError` if JPEG/PNG bytes were cut short.

    cv2 decodes a truncated JPEG without complaint (it fills the missing rows
    with grey and only warns on stderr), so truncation is detected here, from
    the end marker, before decoding.
    """
    if data.startswith(_JPEG_START):
        # Some encoders pad after the end-of-image marker; allow a short tail.
        if _JPEG_END not in data[-64:]:
            raise CorruptImageError("truncated JPEG (no end-of-image marker)")
    elif data.startswith(_PNG_START):
        if _PNG_END not in data[-64:]:
            raise CorruptImageError("truncated PNG (no IEND chunk)")


def decode(data: bytes, channels: int) -> np.ndarray:
    """Decode image bytes to ``uint8`` HxW (channels=1) or HxWx3 RGB (channels=3).

    Raises:
        CorruptImageError: the bytes are empty, truncated or not an image cv2 can read.
    """
    if not data:
        # cv2.imdecode asserts on an empty buffer (a cv2.error naming no file), so say it here.
        raise CorruptImageError("empty file (0 bytes)")
    check_complete(data)
    import cv2

    flag = cv2.IMREAD_GRAYSCALE if channels == 1 else cv2.IMREAD_COLOR
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flag)
    except cv2.error:
        # cv2's own message spans lines and names its C++ source, not the file; the caller names the file.
        image = None
    if image is None:
        raise CorruptImageError("not a readable image")
    if channels == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return image


def crop_to_input(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize a decoded image and crop its bottom centre to ``size``; returns CxHxW.

    Args:
        image: ``uint8`` HxW or HxWx3, any resolution or aspect ratio (it is
            resized to 4:3 regardless, as DroNet does).
        size: model input ``(H, W)``.
    """
    import cv2

    height, width = size
    resized = cv2.resize(image, resize_shape(size), interpolation=cv2.INTER_AREA)
    rows, cols = resized.shape[:2]
    left = (cols - width) // 2
    crop = resized[rows - height :, left : left + width]
    if crop.ndim == 2:
        return crop[np.newaxis]
    return np.ascontiguousarray(crop.transpose(2, 0, 1))


def fit_to_input(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bring an already decoded ``uint8`` HxW frame to the model input; returns 1xHxW.

    Square frames are taken as already cropped and only resized; any other
    shape gets the full :func:`crop_to_input` recipe, as a decoded file would.
    """
    rows, cols = image.shape
    if rows != cols:
        return crop_to_input(image, size)
    if (rows, cols) != size:
        import cv2

        image = cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    return image[np.newaxis]


def load_image(path: Path, size: tuple[int, int], channels: int) -> np.ndarray:
    """Read, decode and preprocess one image file to ``uint8`` CxHxW.

    Raises:
        CorruptImageError: the file is empty, truncated or undecodable, or cannot
            be read at all (a dangling symbolic link, no permission).
    """
    return crop_to_input(decode(read_image_bytes(path), channels), size)


def read_image_bytes(path: Path) -> bytes:
    """Return the bytes of an image file; an unreadable one is a :class:`CorruptImageError`.

    Unreadable is corrupt, not fatal: a dangling link or an unreadable file is
    one bad frame, which ``skip_corrupt`` may drop like a truncated JPEG.
    """
    try:
        return path.read_bytes()
    except OSError as exc:
        if path.is_symlink() and not path.exists():
            raise CorruptImageError(f"dangling symbolic link (its target {os.readlink(path)} does not exist)") from None
        raise CorruptImageError(f"cannot read ({exc.strerror or exc})") from None
