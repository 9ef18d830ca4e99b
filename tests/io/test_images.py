import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from tests.synthetic import textured_scene
from visloc.errors import ImageError, NotFoundError
from visloc.io.images import decode_image, limit_size, load_image


def _encode(rgb: np.ndarray, fmt: str, **kwargs) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format=fmt, **kwargs)
    return buffer.getvalue()


def huge_png_header(width: int, height: int) -> bytes:
    """A PNG whose header claims huge dimensions (a decompression bomb's calling card)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(b""))
        + chunk(b"IEND", b"")
    )


def test_png_and_jpeg_and_pgm_decode_to_rgb():
    rgb = textured_scene(0, (60, 80))
    assert np.array_equal(decode_image(_encode(rgb, "PNG")), rgb)
    assert decode_image(_encode(rgb, "JPEG", quality=95)).shape == (60, 80, 3)
    pgm = decode_image(_encode(rgb[:, :, 0].copy(), "PPM"))
    assert pgm.shape == (60, 80, 3) and np.array_equal(pgm[:, :, 1], rgb[:, :, 0])


def test_exif_orientation_is_applied():
    rgb = textured_scene(0, (60, 80))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90° clockwise to display
    decoded = decode_image(_encode(rgb, "JPEG", exif=exif.tobytes()))
    assert decoded.shape == (80, 60, 3)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "empty file"),
        (b"hello, this is text", "not an image"),
        (_encode(textured_scene(0, (60, 80)), "JPEG")[:300], "corrupt or truncated"),
        (_encode(textured_scene(0, (60, 80)), "PNG")[:-40], "corrupt or truncated"),
        (huge_png_header(100_000, 100_000), "exceeds the limit"),
    ],
    ids=["empty", "text", "truncated-jpeg", "truncated-png", "huge"],
)
def test_bad_images_raise_image_error(data, message):
    with pytest.raises(ImageError, match=message):
        decode_image(data, name="q")


def test_pixel_limit_is_configurable():
    png = _encode(textured_scene(0, (60, 80)), "PNG")
    with pytest.raises(ImageError, match="exceeds"):
        decode_image(png, max_pixels=1000)


def test_missing_file(tmp_path):
    with pytest.raises(NotFoundError):
        load_image(tmp_path / "nope.jpg")


def test_limit_size():
    image = np.zeros((1000, 2000), np.uint8)
    small, scale = limit_size(image, 500)
    assert small.shape == (250, 500) and scale == 0.25
    same, one = limit_size(image, 0)
    assert same is image and one == 1.0
