"""The HTTP service as a real server (uvicorn and its worker processes) on a real SQLite map:
answers, refusals (4xx JSON, never a 5xx), limits on the wire, ids, metrics and docs."""

from __future__ import annotations

import io
import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from tests.io.test_images import huge_png_header
from tests.service.conftest import build_rooms, running_server
from tests.synthetic import random_homography, textured_scene, warped_view

UPLOAD_MB = 4
READ_TIMEOUT_S = 2


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("service")
    db = build_rooms(root)
    options = ["--workers", "2", "--max-upload-mb", str(UPLOAD_MB)]
    options += ["--read-timeout", str(READ_TIMEOUT_S), "--deadline", "60"]
    with running_server(db, *options, log=root / "server.log") as running:
        yield running


def _jpeg(rgb: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(rgb).save(out, "JPEG", quality=95)
    return out.getvalue()


def _png(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(array).save(out, "PNG")
    return out.getvalue()


def _post(url: str, data: bytes, **form: str) -> httpx.Response:
    return httpx.post(
        f"{url}/locate", files={"image": ("q.jpg", data, "image/jpeg")}, data=form, timeout=60
    )


def test_health_and_page(server):
    health = httpx.get(f"{server.url}/health").json()
    assert health["map"] == "rooms" and health["default_method"] == "visloc"
    assert (health["images"], health["places"]) == (9, 3)
    assert health["pool"]["workers"] == 2
    page = httpx.get(server.url)
    assert page.status_code == 200 and "<canvas" in page.text and "visloc: rooms" in page.text
    # Self-contained: no script, style or image from anywhere else.
    assert 'src="http' not in page.text and 'href="http' not in page.text


def test_an_uploaded_view_is_located(server):
    scene = textured_scene(101)
    query = _jpeg(warped_view(scene, random_homography(5, scene.shape[:2])))
    for method in ("visloc", "thesis-sift"):
        answer = _post(server.url, query, method=method)
        assert answer.status_code == 200, answer.text
        body = answer.json()
        assert body["status"] == "localized" and body["place"] == "room-1"
        assert body["method"] == method and body["schema"] == "visloc.localization/2"
        # visloc ranks its shortlist (at most half of this 9-image map); thesis-sift all images.
        assert len(body["candidates"]) == (4 if method == "visloc" else 5)
        assert body["view"]["place"] == "room-1"
        thumbnail = httpx.get(f"{server.url}/views/{body['view']['image_id']}")
        assert thumbnail.headers["content-type"] == "image/jpeg"
        assert max(Image.open(io.BytesIO(thumbnail.content)).size) <= 240


def test_a_map_of_another_local_feature_is_served(tmp_path):
    db = build_rooms(tmp_path, extractor="orb-teblid")
    scene = textured_scene(102)
    query = _jpeg(warped_view(scene, random_homography(5, scene.shape[:2])))
    with running_server(db, "--workers", "1", log=tmp_path / "server.log") as orb:
        answer = _post(orb.url, query)
        assert answer.status_code == 200, answer.text
        assert answer.json()["status"] == "localized" and answer.json()["place"] == "room-2"
        refused = _post(orb.url, query, method="thesis-sift")
        assert refused.status_code == 409, refused.text
        assert "works with 'sift' features only" in refused.json()["detail"]


def test_the_map_top_view(server):
    top = httpx.get(f"{server.url}/map.json").json()
    assert top["name"] == "rooms" and top["metric"] is False  # folders: no poses
    assert len(top["images"]) == 9 and [p["name"] for p in top["places"]] == [
        "room-0",
        "room-1",
        "room-2",
    ]
    assert {i["place"] for i in top["images"]} == {0, 1, 2}


@pytest.mark.parametrize(
    ("data", "form", "status", "text"),
    [
        (b"not an image at all", {}, 422, "not an image"),
        (_jpeg(textured_scene(3))[:400], {}, 422, "corrupt or truncated"),
        (huge_png_header(50_000, 50_000), {}, 422, "exceeds the limit"),
        # 48 KB on the wire, 50 Mpx to decode: refused before decoding.
        (_png(np.zeros((7071, 7071), np.uint8)), {}, 422, "would decode to"),
        (b"", {}, 422, "empty"),
        (_jpeg(textured_scene(3)), {"method": "magic"}, 422, "unknown method"),
        (_jpeg(textured_scene(3)), {"method": "m" * 200}, 422, "at most 64 characters"),
        (_jpeg(textured_scene(3)), {"method": "m" * 900_000}, 400, "exceeded maximum size"),
        (_jpeg(textured_scene(3)), {"method": "asift-3d"}, 409, "no 3-D points"),
        (_jpeg(textured_scene(3)), {"focal": "-3"}, 422, "positive number of pixels"),
        (_jpeg(textured_scene(3)), {"focal": "1e308"}, 422, "positive number of pixels"),
        (_jpeg(textured_scene(3)), {"focal": "5e-324"}, 422, "positive number of pixels"),
        (_jpeg(textured_scene(3)), {"focal": "nan"}, 422, "positive number of pixels"),
        (_jpeg(textured_scene(3)), {"focal": "wide"}, 422, "focal"),
        # Python's float() takes these; a client's number is ASCII decimal only.
        (_jpeg(textured_scene(3)), {"focal": "1_000"}, 422, "a number like 1400"),
        (_jpeg(textured_scene(3)), {"focal": "\u0661\u0660\u0660\u0660"}, 422, "a number like"),
        (_jpeg(textured_scene(3)), {"focal": "infinity"}, 422, "a number like"),
        (_jpeg(textured_scene(3)), {"colour": "red"}, 422, "unknown form field"),
        # A field sent blank is no value: leave it out for the default.
        (_jpeg(textured_scene(3)), {"focal": ""}, 422, "empty"),
        (_jpeg(textured_scene(3)), {"method": "  "}, 422, "empty"),
    ],
)
def test_bad_requests_get_a_4xx_json_error(server, data, form, status, text):
    answer = _post(server.url, data, **form)
    assert answer.status_code == status, answer.text
    body = answer.json()
    assert set(body) == {"error", "detail"} and text in body["detail"]
    assert len(answer.content) < 1000  # nothing the client sent is echoed at length


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((1, 2048), np.uint8),  # long side 2048x the short one
        np.zeros((4000, 1), np.uint8),
        np.random.default_rng(0).integers(0, 256, (1024, 1024, 3), dtype=np.uint8),  # noise
        np.zeros((480, 640, 3), np.uint8),  # black
    ],
    ids=["2048x1", "1x4000", "noise", "black"],
)
def test_degenerate_images_get_an_answer_or_a_4xx(server, image):
    answer = _post(server.url, _png(image))
    assert answer.status_code in (200, 422), answer.text
    body = answer.json()
    if answer.status_code == 200:
        # Noise is not in this map; whatever it finds, the query's features were capped.
        assert body["status"] in ("not_found", "insufficient_features", "ambiguous")
        assert body["n_features"] <= 4000


def test_one_image_part_and_one_of_each_field(server):
    files = [("image", ("a.jpg", b"x", "image/jpeg")), ("image", ("b.jpg", b"y", "image/jpeg"))]
    two_images = httpx.post(f"{server.url}/locate", files=files)
    assert two_images.status_code == 400 and two_images.json()["error"] == "BadForm"
    image = [("image", ("a.jpg", _jpeg(textured_scene(3)), "image/jpeg"))]
    two_methods = httpx.post(
        f"{server.url}/locate", files=image, data={"method": ["visloc", "thesis-sift"]}
    )
    assert two_methods.status_code == 422 and "one 'method'" in two_methods.json()["detail"]
    missing = httpx.post(f"{server.url}/locate", files={"method": (None, "visloc")})
    assert missing.status_code == 422 and "image" in missing.json()["detail"]
    urlencoded = httpx.post(f"{server.url}/locate", data={"method": "visloc"})
    assert urlencoded.status_code == 415
    as_json = httpx.post(f"{server.url}/locate", json={"image": "x"})
    assert as_json.status_code == 415


def _raw(port: int, data: bytes, wait_s: float) -> tuple[bytes, float]:
    """Send ``data``, then read what comes back until the server closes or ``wait_s``."""
    started = time.monotonic()
    with socket.create_connection(("127.0.0.1", port), timeout=wait_s) as sock:
        sock.sendall(data)
        received = b""
        try:
            while chunk := sock.recv(65536):
                received += chunk
                if b"\r\n\r\n" in received and b'"detail"' in received:
                    break
        except TimeoutError:
            pass
    return received, time.monotonic() - started


_PART_HEAD = (
    b'--b\r\nContent-Disposition: form-data; name="image"; filename="a.jpg"\r\n'
    b"Content-Type: image/jpeg\r\n\r\n"
)


def test_an_oversized_upload_is_refused_from_its_length(server):
    head = (
        "POST /locate HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        "Content-Type: multipart/form-data; boundary=b\r\n"
        f"Content-Length: {200 * 2**20}\r\n\r\n"
    ).encode()
    # 200 MiB announced, 1 KiB sent: the 413 comes without waiting for the rest.
    received, took = _raw(server.port, head + b"x" * 1024, wait_s=10)
    assert received.startswith(b"HTTP/1.1 413") and took < 5
    # Streamed without a length (chunked): refused once the limit is passed.
    chunked = httpx.post(
        f"{server.url}/locate",
        content=iter([_PART_HEAD] + [b"\xff" * 2**20] * (UPLOAD_MB + 2)),
        headers={"content-type": "multipart/form-data; boundary=b"},
    )
    assert chunked.status_code == 413 and chunked.json()["error"] == "UploadTooLarge"
    assert httpx.get(f"{server.url}/health").status_code == 200


def test_slow_clients_are_disconnected(server):
    partial_headers = b"POST /locate HTTP/1.1\r\nHost: 127.0.0.1\r\n"
    _, took = _raw(server.port, partial_headers, wait_s=READ_TIMEOUT_S * 5)
    assert took < READ_TIMEOUT_S * 4  # closed by the server, not by our own timeout
    stalled_body = (
        b"POST /locate HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        b"Content-Type: multipart/form-data; boundary=b\r\nContent-Length: 5000\r\n\r\n--b\r\n"
    )
    received, took = _raw(server.port, stalled_body, wait_s=READ_TIMEOUT_S * 5)
    assert received.startswith(b"HTTP/1.1 408") and took < READ_TIMEOUT_S * 4


def test_request_ids_access_log_and_metrics(server):
    given = httpx.get(f"{server.url}/health", headers={"X-Request-ID": "trace-42"})
    assert given.headers["x-request-id"] == "trace-42"
    made = httpx.get(f"{server.url}/health", headers={"X-Request-ID": "<bad id>"})
    assert len(made.headers["x-request-id"]) == 32
    _post(server.url, _jpeg(textured_scene(101)))
    entries = [json.loads(line) for line in server.log_lines() if line.startswith("{")]
    assert any(e["request_id"] == "trace-42" and e["path"] == "/health" for e in entries)
    assert {"status", "ms", "bytes_in", "bytes_out", "method"} <= set(entries[-1])
    metrics = httpx.get(f"{server.url}/metrics").text
    assert 'visloc_requests_total{route="/locate",status="200"}' in metrics
    assert 'visloc_stage_seconds_count{method="visloc",stage="features"}' in metrics
    assert "visloc_queue_depth" in metrics


def test_errors_for_unknown_routes_and_docs_without_cdn(server):
    missing = httpx.get(f"{server.url}/nowhere")
    assert missing.status_code == 404 and missing.json()["error"] == "NotFound"
    wrong_verb = httpx.get(f"{server.url}/locate")
    assert wrong_verb.status_code == 405 and wrong_verb.json()["error"] == "MethodNotAllowed"
    assert wrong_verb.headers["allow"] == "POST"
    trace = httpx.request("TRACE", f"{server.url}/health")
    assert trace.status_code == 405 and trace.headers["allow"] == "GET"
    assert trace.json()["error"] == "MethodNotAllowed"
    assert httpx.get(f"{server.url}/views/999999").status_code == 404
    # int() would read these as view 9: a view id is ASCII digits only.
    for odd in ("%0A9", "%20" + "9", "+9", "%D9%A9"):
        refused = httpx.get(f"{server.url}/views/{odd}")
        assert refused.status_code == 422 and set(refused.json()) == {"error", "detail"}, odd
    docs = httpx.get(f"{server.url}/docs").text
    assert "/locate" in docs and "<script" not in docs and "cdn" not in docs.lower()
    schema = httpx.get(f"{server.url}/openapi.json").json()
    assert "multipart/form-data" in schema["paths"]["/locate"]["post"]["requestBody"]["content"]


def test_fuzzing_every_route_finds_no_server_error_and_the_schema_holds(server, tmp_path):
    """Property-based requests generated from the OpenAPI schema (schemathesis): whatever
    they hold, the answer is never a 5xx, and every answer conforms to the document (its
    status, media type, headers and body are the ones declared; a request the schema forbids
    is refused). Left out: that every schema-valid request is accepted (the schema cannot say
    that an upload must be a decodable image, or that odometry needs a posed map), and that
    every schema-violating one is refused — in a multipart form an empty array is no part at
    all, the same bytes as an optional field left out (the refusals of bad, blank, unknown and
    repeated fields are tested above)."""
    command = [str(Path(sys.executable).parent / "schemathesis"), "run"]
    command += [f"{server.url}/openapi.json", "--checks", "all"]
    command += ["--exclude-checks", "positive_data_acceptance,negative_data_rejection"]
    command += ["--max-examples", "100", "--seed", "1", "--no-color"]
    command += ["--report-dir", str(tmp_path)]
    run = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    # Every generated case passed (warnings about test data, such as frames sent to sessions
    # that do not exist, are no failures).
    counted = re.search(r"(\d+) generated, (\d+) passed", run.stdout)
    assert counted and counted[1] == counted[2], run.stdout[-3000:]
    assert "failed" not in run.stdout.split("Test cases:")[-1], run.stdout[-3000:]
    assert httpx.get(f"{server.url}/health").json()["pool"]["restarts"] == 0
