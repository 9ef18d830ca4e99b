"""The HTTP service as a real server (uvicorn in a subprocess) on a real SQLite map."""

from __future__ import annotations

import io
import socket
import subprocess
import sys
import time

import httpx
import numpy as np
import pytest
from PIL import Image

from tests.io.test_images import huge_png_header
from tests.synthetic import random_homography, textured_scene, warped_view, write_places
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map
from visloc.service.app import MAX_UPLOAD_BYTES
from visloc.store import MapStore


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("service")
    write_places(root / "data", n_places=3, views=3)
    db = root / "map.db"
    with MapStore.open(str(db), create=True) as store, LocalExecutor() as executor:
        build_map(read_dataset("folders", root / "data"), store, executor, name="rooms")
    port = _free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "visloc", "serve", "--db", str(db), "--port", str(port)],
        stderr=subprocess.PIPE,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{url}/health", timeout=1).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            pytest.fail(f"server did not start: {process.stderr.read() if process.stderr else ''}")
        time.sleep(0.2)
    yield url
    process.terminate()
    process.wait(timeout=20)


def _jpeg(rgb: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(rgb).save(out, "JPEG", quality=95)
    return out.getvalue()


def _post(url: str, data: bytes, **form: str) -> httpx.Response:
    return httpx.post(
        f"{url}/locate", files={"image": ("q.jpg", data, "image/jpeg")}, data=form, timeout=60
    )


def test_health_and_page(server):
    health = httpx.get(f"{server}/health").json()
    assert health == {
        "status": "ok",
        "map": "rooms",
        "images": 9,
        "places": 3,
        "default_method": "visloc",
    }
    page = httpx.get(server)
    assert page.status_code == 200 and "<form" in page.text and "rooms" in page.text


def test_an_uploaded_view_is_located(server):
    scene = textured_scene(101)
    query = _jpeg(warped_view(scene, random_homography(5, scene.shape[:2])))
    for method in ("visloc", "thesis-sift"):
        answer = _post(server, query, method=method)
        assert answer.status_code == 200, answer.text
        body = answer.json()
        assert body["status"] == "localized" and body["place"] == "room-1"
        assert body["method"] == method and body["schema"] == "visloc.localization/2"
        # visloc ranks its shortlist (at most half of this 9-image map); thesis-sift all images.
        assert len(body["candidates"]) == (4 if method == "visloc" else 5)
        assert body["view"]["place"] == "room-1"


@pytest.mark.parametrize(
    ("data", "form", "status", "text"),
    [
        (b"not an image at all", {}, 422, "not an image"),
        (_jpeg(textured_scene(3))[:400], {}, 422, "corrupt or truncated"),
        (huge_png_header(50_000, 50_000), {}, 422, "exceeds the limit"),
        (b"", {}, 422, "empty"),
        (_jpeg(textured_scene(3)), {"method": "magic"}, 422, "unknown method"),
        (_jpeg(textured_scene(3)), {"method": "asift-3d"}, 409, "no 3-D points"),
        (_jpeg(textured_scene(3)), {"focal": "-3"}, 422, "must be a positive number"),
        (_jpeg(textured_scene(3)), {"focal": "wide"}, 422, "focal"),
    ],
)
def test_bad_requests_get_a_4xx_json_error(server, data, form, status, text):
    answer = _post(server, data, **form)
    assert answer.status_code == status, answer.text
    body = answer.json()
    assert set(body) == {"error", "detail"} and text in body["detail"]


def test_requests_without_an_image_or_too_large_are_refused(server):
    missing = httpx.post(f"{server}/locate", data={"method": "visloc"})
    assert missing.status_code == 422 and "image" in missing.json()["detail"]
    huge = _post(server, b"\xff" * (MAX_UPLOAD_BYTES + 10))
    assert huge.status_code == 413 and huge.json()["error"] == "UploadTooLarge"
    # The server still answers after every refusal.
    assert httpx.get(f"{server}/health").status_code == 200
