"""Odd images against every method of a real server whose map serves them all (an RGB-D map
with 3-D points and every seed method's index): never a 5xx, and an image with no structure
is never answered ``localized``."""

from __future__ import annotations

import io

import cv2
import httpx
import numpy as np
import pytest
from PIL import Image

from tests.io.test_images import huge_png_header
from tests.methods.test_asift3d import MAP_POSES
from tests.service.conftest import running_server
from tests.synthetic import look_pose, render_wall, wall_texture, write_rgbd_frames
from visloc.actions.maps import index_request
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map, default_indexes
from visloc.methods import methods
from visloc.store import MapStore

SEED_INDEXES = ("hierarchical", "compact-topological")


@pytest.fixture(scope="module")
def every_method_server(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    scene = write_rgbd_frames(root / "scene", MAP_POSES)
    db = root / "map.db"
    indexes = default_indexes() + [index_request(m, []) for m in SEED_INDEXES]
    with MapStore.open(str(db), create=True) as store, LocalExecutor(2) as executor:
        build_map(read_dataset("7scenes", scene), store, executor, name="wall", indexes=indexes)
    with running_server(db, "--workers", "2", log=root / "server.log") as running:
        yield running


def _encode(array: np.ndarray, kind: str, **params) -> bytes:
    out = io.BytesIO()
    Image.fromarray(array).save(out, kind, **params)
    return out.getvalue()


def _odd_images() -> dict[str, bytes]:
    rng = np.random.default_rng(7)
    noise = rng.integers(0, 256, (540, 960, 3), dtype=np.uint8)
    wall, _ = render_wall(wall_texture(), look_pose((0.1, 0.05, 0.15), 1.5))
    jpeg = _encode(wall, "JPEG", quality=90)
    cmyk = io.BytesIO()
    Image.fromarray(wall).convert("CMYK").save(cmyk, "JPEG")
    ok, grey16 = cv2.imencode(".png", (rng.integers(0, 65535, (300, 400))).astype(np.uint16))
    assert ok
    return {
        "1x1": _encode(np.zeros((1, 1), np.uint8), "PNG"),
        "1x4000": _encode(np.full((4000, 1), 128, np.uint8), "PNG"),
        "2048x1": _encode(np.full((1, 2048, 3), 200, np.uint8), "PNG"),
        "noise": _encode(noise, "PNG"),
        "black": _encode(np.zeros((480, 640, 3), np.uint8), "PNG"),
        "16-bit grey": grey16.tobytes(),
        "rgba": _encode(np.dstack([wall, np.full(wall.shape[:2], 128, np.uint8)]), "PNG"),
        "palette gif": _encode(wall[::2, ::2], "GIF"),
        "bmp": _encode(wall, "BMP"),
        "tiff": _encode(wall, "TIFF"),
        "webp": _encode(wall, "WEBP"),
        "cmyk jpeg": cmyk.getvalue(),
        "progressive jpeg": _encode(wall, "JPEG", progressive=True),
        "truncated jpeg": jpeg[: len(jpeg) // 3],
        "jpeg header only": jpeg[:200],
        "lying png header": huge_png_header(60_000, 60_000),
        "empty": b"",
        "random bytes": rng.integers(0, 256, 5000, dtype=np.uint8).tobytes(),
        "the wall": jpeg,
    }


ODD = _odd_images()


@pytest.mark.parametrize("method", list(methods()))
def test_odd_images_never_get_a_server_error(every_method_server, method):
    for name, data in ODD.items():
        answer = httpx.post(
            f"{every_method_server.url}/locate",
            files={"image": ("odd", data, "application/octet-stream")},
            data={"method": method},
            timeout=120,
        )
        assert answer.status_code < 500, (name, answer.status_code, answer.text[:300])
        body = answer.json()
        if answer.status_code == 200:
            assert body["method"] == method, name
            if name in ("1x1", "1x4000", "2048x1", "black"):
                assert body["status"] == "insufficient_features", (name, body["status"])
            if name == "noise":
                # No structure: whatever the method scored, not "you are here".
                assert body["status"] != "localized", (method, body.get("reason"))
        else:
            assert set(body) == {"error", "detail"}, (name, body)
    assert httpx.get(f"{every_method_server.url}/health").json()["pool"]["restarts"] == 0


def test_the_wall_itself_is_still_localized_by_every_method(every_method_server):
    """The structure guard lets a real view through (it only removes chance answers)."""
    for method in methods():
        body = httpx.post(
            f"{every_method_server.url}/locate",
            files={"image": ("wall.jpg", ODD["the wall"], "image/jpeg")},
            data={"method": method},
            timeout=120,
        ).json()
        assert body["status"] in ("localized", "uncertain"), (method, body.get("reason"))
        if body["status"] == "localized":
            assert body["view"] is not None and body["place"] is not None
