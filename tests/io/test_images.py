import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from tests.synthetic import textured_scene
from visloc.errors import ImageError, NotFoundError
from visloc.io.images import decode_image, exif_camera, limit_size, load_image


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


def _jpeg_with_exif(tags: dict[int, float]) -> bytes:
    exif = Image.Exif()
    sub = exif.get_ifd(0x8769)
    sub.update(tags)
    out = io.BytesIO()
    Image.fromarray(np.zeros((300, 400, 3), np.uint8)).save(out, "JPEG", exif=exif.tobytes())
    return out.getvalue()


def test_exif_focal_length_gives_the_query_camera():
    # 28 mm equivalent: 28 / 43.27 mm of the 500 px diagonal.
    camera = exif_camera(_jpeg_with_exif({0xA405: 28}), 400, 300)
    assert camera is not None
    assert camera.fx == pytest.approx(28 / np.hypot(36, 24) * 500)
    assert (camera.cx, camera.cy, camera.width, camera.height) == (200, 150, 400, 300)
    # 4 mm lens, 1000 px/mm on a sensor recorded 4000 px wide, decoded at 400 px.
    focal_plane = {0x920A: 4.0, 0xA20E: 1000.0, 0xA210: 4, 0xA002: 4000}
    assert exif_camera(_jpeg_with_exif(focal_plane), 400, 300).fx == pytest.approx(400.0)
    assert exif_camera(_jpeg_with_exif({}), 400, 300) is None
    assert exif_camera(b"not an image", 400, 300) is None


def test_a_large_jpeg_is_decoded_small_and_its_camera_scaled():
    import io

    from PIL import Image

    from visloc.io.images import ImageOptions, decode_query, decode_reduced

    big = Image.fromarray(np.random.default_rng(0).integers(0, 255, (3000, 4000, 3), np.uint8))
    data = io.BytesIO()
    big.save(data, "JPEG", quality=80)
    rgb, scale = decode_reduced(data.getvalue(), reduce_to=1024)
    # Scaled in the JPEG decoder by 1/2: 1/4 would fall below the working 1024 pixels.
    assert rgb.shape == (1500, 2000, 3) and scale == 0.5
    whole, one = decode_reduced(data.getvalue())
    assert whole.shape == (3000, 4000, 3) and one == 1.0
    rgb, camera = decode_query(data.getvalue(), name="q", options=ImageOptions(), focal=3200.0)
    assert camera.fx == 1600.0 and (camera.width, camera.height) == (2000, 1500)
    png = io.BytesIO()
    big.save(png, "PNG")
    rgb, scale = decode_reduced(png.getvalue(), reduce_to=1000)  # whole factors: 1/4
    assert rgb.shape == (750, 1000, 3) and scale == 0.25


def test_a_thin_image_keeps_one_pixel():
    from visloc.io.images import limit_size

    thin, scale = limit_size(np.zeros((1, 4096), np.uint8), 1024)
    assert thin.shape == (1, 1024) and scale == 0.25


def test_an_image_that_would_decode_too_large_is_refused_before_decoding():
    from PIL import Image

    from visloc.errors import ImageError
    from visloc.io.images import decode_reduced

    png = io.BytesIO()
    Image.fromarray(np.zeros((3000, 3000), np.uint8)).save(png, "PNG")
    with pytest.raises(ImageError, match="would decode to 9000000 pixels"):
        decode_reduced(png.getvalue(), max_decoded=4_000_000)
    jpeg = io.BytesIO()
    Image.fromarray(np.zeros((3000, 3000, 3), np.uint8)).save(jpeg, "JPEG")
    # A JPEG is reduced in the decoder first (1/2: 1500x1500), then it fits.
    rgb, scale = decode_reduced(jpeg.getvalue(), reduce_to=1024, max_decoded=4_000_000)
    assert rgb.shape == (1500, 1500, 3) and scale == 0.5


def _modes(size: tuple[int, int]) -> dict[str, bytes]:
    """The same grey ramp in every mode Pillow decodes, as PNG (TIFF for 32-bit grey)."""
    height, width = size
    grey = np.tile(np.linspace(0, 255, width, dtype=np.uint8), (height, 1))
    rgb = np.dstack([grey] * 3)
    images = {
        "P": (Image.fromarray(rgb).convert("P"), "PNG"),
        "1": (Image.fromarray(grey).convert("1"), "PNG"),
        "L": (Image.fromarray(grey), "PNG"),
        "I;16": (Image.fromarray(grey.astype(np.uint16) * 257), "PNG"),
        "LA": (Image.fromarray(grey).convert("LA"), "PNG"),
        "RGBA": (Image.fromarray(rgb).convert("RGBA"), "PNG"),
        "CMYK": (Image.fromarray(rgb).convert("CMYK"), "JPEG"),
        "I": (Image.fromarray(grey.astype(np.int32) * 257), "TIFF"),
    }
    out = {}
    for mode, (image, fmt) in images.items():
        data = io.BytesIO()
        image.save(data, fmt)
        assert Image.open(io.BytesIO(data.getvalue())).mode == mode
        out[mode] = data.getvalue()
    return out


@pytest.mark.parametrize("size", [(300, 400), (2100, 2200)])
def test_every_mode_pillow_decodes_is_read_at_any_allowed_size(size):
    from visloc.io.images import decode_reduced

    for mode, data in _modes(size).items():
        rgb, scale = decode_reduced(data, reduce_to=1024)
        expected = 0.5 if size[1] >= 2048 else 1.0
        assert rgb.dtype == np.uint8 and rgb.shape[2] == 3 and scale == expected, mode
        # The ramp survives: 16- and 32-bit grey scaled to 8 bits, not clipped to white.
        left, right = rgb[:, : rgb.shape[1] // 10].mean(), rgb[:, -rgb.shape[1] // 10 :].mean()
        assert left < 40 and right > 215, (mode, left, right)
