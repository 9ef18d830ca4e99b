"""Decode images safely: format check, pixel limit before decoding, EXIF orientation."""

from __future__ import annotations

import io
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from visloc.config import bounded
from visloc.errors import ImageError, NotFoundError, OptionError
from visloc.types import Camera, CameraSource

#: Images wider or taller than this are refused before decoding (decompression bombs).
DEFAULT_MAX_PIXELS = 50_000_000


@dataclass(frozen=True)
class ImageOptions:
    """Decoding limits and the working resolution."""

    max_pixels: int = bounded(DEFAULT_MAX_PIXELS, 1, 500_000_000)
    #: Pixels actually decoded, at most (after a JPEG's in-decoder reduction; other formats
    #: decode whole): bounds a query's decoding memory to ~4 bytes a pixel.
    max_decoded_pixels: int = bounded(25_000_000, 1, 500_000_000)
    #: The longer side is scaled down to this many pixels before feature extraction (0 = never).
    max_side: int = bounded(1024, 0, 16384)


#: File endings the dataset readers pick up as images.
IMAGE_SUFFIXES = frozenset(
    {".jpg", ".jpeg", ".png", ".pgm", ".ppm", ".pbm", ".bmp", ".tif", ".tiff", ".webp"}
)


#: Image files larger than this are refused before they are read (a 50 Mpx PNG is ~150 MB).
MAX_FILE_BYTES = 256 * 1024 * 1024


def read_image_bytes(path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of an image file, with a clear error when it is missing, unreadable or
    larger than ``max_bytes`` (checked before reading)."""
    path = Path(path)
    if not path.is_file():
        raise NotFoundError(f"no image file at {path}")
    try:
        with path.open("rb") as handle:
            size = os.fstat(handle.fileno()).st_size
            data = handle.read(max_bytes + 1) if size <= max_bytes else b""
    except OSError as exc:
        raise ImageError(f"cannot read {path}: {exc.strerror or exc}") from exc
    if size > max_bytes or len(data) > max_bytes:
        raise ImageError(
            f"{path}: {max(size, len(data)) / 2**20:.0f} MiB file exceeds the limit of "
            f"{max_bytes / 2**20:.0f} MiB"
        )
    return data


def decode_image(
    data: bytes, *, name: str = "image", max_pixels: int = DEFAULT_MAX_PIXELS
) -> np.ndarray:
    """Decode encoded image bytes into an RGB uint8 array (H, W, 3), EXIF orientation applied.

    Raises :class:`ImageError` for empty, truncated, corrupt or unknown data, and for images
    with more than ``max_pixels`` pixels (checked from the header, before decoding).
    """
    return decode_reduced(data, name=name, max_pixels=max_pixels)[0]


#: Modes Pillow's ``reduce`` takes; every other mode is made 8-bit L or RGB(A) first.
_REDUCIBLE = ("L", "LA", "RGB", "RGBA", "CMYK", "YCbCr")


def eight_bit(image: Image.Image) -> Image.Image:
    """The image in a mode of 8 bits a channel that ``reduce`` and ``convert("RGB")`` take:
    palette and 1-bit images as RGB(A), 16- and 32-bit grey scaled to 8 bits (not clipped:
    ``convert`` would turn every value above 255 white), float grey clipped to 0-255."""
    if image.mode in _REDUCIBLE:
        return image
    if image.mode in ("1", "P", "PA", "La", "RGBa", "RGBX", "LAB", "HSV"):
        return image.convert("RGBA" if "transparency" in image.info else "RGB")
    grey = np.asarray(image)
    if image.mode.startswith("I") and grey.size and int(grey.max()) > 255:
        scaled = (np.clip(grey, 0, 65535).astype(np.uint32) >> 8).astype(np.uint8)
    else:
        scaled = np.clip(grey, 0, 255).astype(np.uint8)
    return Image.fromarray(np.ascontiguousarray(scaled), mode="L")


def decode_reduced(
    data: bytes,
    *,
    name: str = "image",
    max_pixels: int = DEFAULT_MAX_PIXELS,
    reduce_to: int = 0,
    max_decoded: int = 0,
) -> tuple[np.ndarray, float]:
    """Like :func:`decode_image`, but an image at least twice ``reduce_to`` on its longer side
    is decoded smaller by a whole factor (JPEG: in the decoder itself, at 1/2, 1/4 or 1/8),
    never below ``reduce_to``; returns the array and its scale to the original pixels.

    That bounds the memory a huge upload costs: a 7071x7071 JPEG decodes at 884x884. An image
    that would still decode to more than ``max_decoded`` pixels (0: no such cap) is refused
    before decoding (a 7071x7071 PNG cannot be decoded smaller).
    """
    if not data:
        raise ImageError(f"{name}: empty file (0 bytes)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image: Image.Image = Image.open(io.BytesIO(data))
            width, height = image.size
            if width <= 0 or height <= 0:
                raise ImageError(f"{name}: image has no pixels ({width}x{height})")
            if width * height > max_pixels:
                raise ImageError(
                    f"{name}: {width}x{height} image exceeds the limit of {max_pixels} pixels"
                )
            longer = max(width, height)
            if reduce_to > 0 and longer >= 2 * reduce_to and image.format == "JPEG":
                factor = longer // reduce_to
                image.draft("RGB", (max(1, width // factor), max(1, height // factor)))
            decoded = image.size[0] * image.size[1]
            if max_decoded and decoded > max_decoded:
                raise ImageError(
                    f"{name}: a {image.format or ''} image of {width}x{height} would decode to "
                    f"{decoded} pixels, over the limit of {max_decoded} (send a JPEG, or a "
                    "smaller image)"
                )
            image.load()
            image = eight_bit(image)
            longer_now = max(image.size)
            if reduce_to > 0 and longer_now >= 2 * reduce_to:
                image = image.reduce(longer_now // reduce_to)
            scale = image.size[0] / width
            image = ImageOps.exif_transpose(image)
            rgb = np.asarray(image.convert("RGB"))
    except ImageError:
        raise
    except UnidentifiedImageError as exc:
        raise ImageError(f"{name}: not an image, or a format visloc cannot read") from exc
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise ImageError(f"{name}: image exceeds the limit of {max_pixels} pixels ({exc})") from exc
    except (OSError, ValueError, SyntaxError, MemoryError) as exc:
        raise ImageError(f"{name}: corrupt or truncated image ({exc})") from exc
    return np.ascontiguousarray(rgb), scale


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
    # A side never rounds to nothing (a 2048x1 image stays one pixel high).
    size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scale


def load_depth(path: str | Path) -> np.ndarray:
    """A 16-bit depth image (millimetres, 0 = invalid) as uint16 (H, W)."""
    data = read_image_bytes(path)
    depth = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if depth is None or depth.ndim != 2 or depth.dtype != np.uint16:
        raise ImageError(f"{path}: not a 16-bit single-channel depth image")
    return depth


#: EXIF tags (the Exif sub-IFD) that give a camera's focal length.
_EXIF_IFD = 0x8769
_FOCAL_LENGTH = 0x920A
_FOCAL_35MM = 0xA405
_FOCAL_PLANE_X_RESOLUTION = 0xA20E
_FOCAL_PLANE_UNIT = 0xA210
_PIXEL_X_DIMENSION = 0xA002
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}
#: The diagonal of a 36 x 24 mm frame, which "35 mm equivalent" focal lengths refer to.
_FULL_FRAME_DIAGONAL_MM = float(np.hypot(36.0, 24.0))


def exif_camera(data: bytes, width: int, height: int) -> Camera | None:
    """The pinhole camera an image's EXIF implies (principal point at the centre), or None
    without a usable focal length. ``width`` x ``height`` is the decoded (upright) image.

    The focal length in pixels comes from the 35 mm equivalent (f35 / 43.27 mm x the image
    diagonal in pixels; phones write it, and it survives resizing), else from the focal length
    and the focal-plane resolution (pixels per unit at the recorded pixel width, scaled to
    the decoded one).
    """
    try:
        tags = Image.open(io.BytesIO(data)).getexif().get_ifd(_EXIF_IFD)
    except (OSError, ValueError, SyntaxError, UnidentifiedImageError):
        return None
    focal_px = None
    equivalent = _positive(tags.get(_FOCAL_35MM))
    if equivalent:
        focal_px = equivalent / _FULL_FRAME_DIAGONAL_MM * float(np.hypot(width, height))
    focal_mm = _positive(tags.get(_FOCAL_LENGTH))
    resolution = _positive(tags.get(_FOCAL_PLANE_X_RESOLUTION))
    unit = _UNIT_MM.get(int(_positive(tags.get(_FOCAL_PLANE_UNIT)) or 2))
    recorded_width = _positive(tags.get(_PIXEL_X_DIMENSION))
    if focal_px is None and focal_mm and resolution and unit and recorded_width:
        focal_px = focal_mm * resolution / unit * max(width, height) / recorded_width
    if focal_px is None:
        return None
    return centred_camera(focal_px, width, height, "exif")


def _positive(value: object) -> float | None:
    try:
        number = float(value)  # type: ignore[arg-type]  # any EXIF value: float() decides
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return number if np.isfinite(number) and number > 0 else None


#: Focal lengths (pixels) a camera can have: from a fish-eye on a thumbnail to a telephoto.
FOCAL_RANGE = (1.0, 1_000_000.0)


def check_focal(focal: float | None, label: str = "focal length") -> float | None:
    """A user-given focal length (pixels), refused unless finite and within FOCAL_RANGE."""
    low, high = FOCAL_RANGE
    if focal is not None and not (np.isfinite(focal) and low <= focal <= high):
        shown = f"{focal:.6g}" if isinstance(focal, float) else str(focal)[:40]
        raise OptionError(
            f"{label} must be a positive number of pixels ({low:g}-{high:g}), got {shown}"
        )
    return focal


def centred_camera(focal: float, width: int, height: int, source: CameraSource = "given") -> Camera:
    """A pinhole camera with square pixels and the principal point at the image centre."""
    return Camera(focal, focal, width / 2.0, height / 2.0, width, height, source)


def decode_query(
    data: bytes, *, name: str, options: ImageOptions, focal: float | None = None
) -> tuple[np.ndarray, Camera | None]:
    """A query image and its camera: ``focal`` pixels (of the image as sent) when given,
    else what its EXIF implies, else None (unknown: the method decides). Decoded within the
    options' pixel limits; a large image is decoded nearer the working resolution
    (``max_side``) and the camera scaled with it."""
    check_focal(focal)
    rgb, scale = decode_reduced(
        data,
        name=name,
        max_pixels=options.max_pixels,
        reduce_to=options.max_side,
        max_decoded=options.max_decoded_pixels,
    )
    height, width = rgb.shape[:2]
    if focal is None:
        return rgb, exif_camera(data, width, height)
    return rgb, centred_camera(focal * scale, width, height)
