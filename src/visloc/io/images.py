"""Decode images safely: format check, pixel limit before decoding, EXIF orientation."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from visloc.config import DEFAULT_MAX_PIXELS
from visloc.errors import ImageError, NotFoundError

#: File endings the dataset readers pick up as images.
IMAGE_SUFFIXES = frozenset(
    {".jpg", ".jpeg", ".png", ".pgm", ".ppm", ".pbm", ".bmp", ".tif", ".tiff", ".webp"}
)


def read_image_bytes(path: str | Path) -> bytes:
    """The bytes of an image file, with a clear error when it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise NotFoundError(f"no image file at {path}")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ImageError(f"cannot read {path}: {exc.strerror or exc}") from exc


def decode_image(
    data: bytes, *, name: str = "image", max_pixels: int = DEFAULT_MAX_PIXELS
) -> np.ndarray:
    """Decode encoded image bytes into an RGB uint8 array (H, W, 3), EXIF orientation applied.

    Raises :class:`ImageError` for empty, truncated, corrupt or unknown data, and for images
    with more than ``max_pixels`` pixels (checked from the header, before decoding).
    """
    if not data:
        raise ImageError(f"{name}: empty file (0 bytes)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data))
            width, height = image.size
            if width <= 0 or height <= 0:
                raise ImageError(f"{name}: image has no pixels ({width}x{height})")
            if width * height > max_pixels:
                raise ImageError(
                    f"{name}: {width}x{height} image exceeds the limit of {max_pixels} pixels"
                )
            image.load()
            image = ImageOps.exif_transpose(image)
            rgb = np.asarray(image.convert("RGB"))
    except ImageError:
        raise
    except UnidentifiedImageError as exc:
        raise ImageError(f"{name}: not an image, or a format visloc cannot read") from exc
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise ImageError(f"{name}: image exceeds the limit of {max_pixels} pixels ({exc})") from exc
    except (OSError, ValueError, SyntaxError) as exc:
        raise ImageError(f"{name}: corrupt or truncated image ({exc})") from exc
    return np.ascontiguousarray(rgb)


def load_image(path: str | Path, *, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Read and decode an image file into RGB uint8 (see :func:`decode_image`)."""
    return decode_image(read_image_bytes(path), name=str(path), max_pixels=max_pixels)


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """Grey levels (uint8, H x W) of an RGB image."""
    if rgb.ndim == 2:
        return rgb
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def limit_size(image: np.ndarray, max_side: int) -> tuple[np.ndarray, float]:
    """Scale the image down so its longer side is at most ``max_side``; returns it and the scale.

    ``max_side = 0`` leaves every image as it is.
    """
    longer = max(image.shape[:2])
    if max_side <= 0 or longer <= max_side:
        return image, 1.0
    scale = max_side / longer
    size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scale


def load_depth(path: str | Path) -> np.ndarray:
    """A 16-bit depth image (millimetres, 0 = invalid) as uint16 (H, W)."""
    data = read_image_bytes(path)
    depth = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if depth is None or depth.ndim != 2 or depth.dtype != np.uint16:
        raise ImageError(f"{path}: not a 16-bit single-channel depth image")
    return depth
