"""The page ``GET /`` in a real headless browser (Debian's chromium driven by Playwright): a
photo is picked, the answer comes back, the map's top view shows the estimated camera — on a
generated RGB-D wall (exact geometry) and on a real 7-Scenes frame."""

from __future__ import annotations

import json
import shutil
import time

import cv2
import httpx
import numpy as np
import pytest

from tests.methods.test_asift3d import MAP_POSES
from tests.service.conftest import running_server
from tests.synthetic import look_pose, render_wall, wall_texture, write_rgbd_frames
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.build import build_map
from visloc.store import MapStore

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


KEY = "a-key-for-the-page-test-0123"


def _serve_map(root, dataset, name, *options):
    db = root / "map.db"
    with MapStore.open(str(db), create=True) as store, LocalExecutor(2) as executor:
        build_map(dataset, store, executor, name=name)
    return running_server(db, "--workers", "1", *options, log=root / "server.log")


@pytest.fixture(scope="module", params=["open", "keyed"])
def wall_server(request, tmp_path_factory):
    root = tmp_path_factory.mktemp("page")
    scene = write_rgbd_frames(root / "scene", MAP_POSES)
    options = []
    if request.param == "keyed":
        (root / "keys.txt").write_text(KEY + "\n")
        options = ["--api-keys", str(root / "keys.txt")]
    with _serve_map(root, read_dataset("7scenes", scene), "wall", *options) as running:
        running.key = KEY if request.param == "keyed" else None
        yield running


@pytest.fixture(scope="module")
def kitchen_server(shared_data, tmp_path_factory):
    root = tmp_path_factory.mktemp("page-kitchen")
    options = SevenScenesOptions(stride=20, until=400, focal=518.2)
    dataset = read_dataset("7scenes", shared_data / "7scenes-redkitchen", options)
    with _serve_map(root, dataset, "kitchen") as running:
        yield running


def _wait_for(page, expression: str, timeout: float) -> None:
    """Poll a JavaScript expression until it is true (Playwright's wait_for_function evaluates
    its predicate with eval, which the page's Content-Security-Policy rightly refuses; an
    evaluation from the driver is not subject to it)."""
    deadline = time.monotonic() + timeout / 1000
    while not page.evaluate(expression):
        if time.monotonic() > deadline:
            raise TimeoutError(f"{expression} did not become true")
        time.sleep(0.1)


def _locate_in_browser(url: str, photo, screenshot, key: str | None = None) -> dict:
    """Open the page (entering the key where it asks for one), pick the photo, wait for the
    answer; what the page shows and drew, and what the browser's console said."""
    # The page test needs the browser: `make test` installs Debian's chromium.
    assert CHROMIUM, "chromium is not installed (make test installs it with apt-get)"
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 800, "height": 1000})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            # A Content-Security-Policy violation is a console error, not a page error.
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto(url)
            if key is not None:
                _wait_for(page, "window.visloc.state === 'key'", timeout=30_000)
                page.fill("#key", key)
                page.click("#usekey")
            _wait_for(page, "window.visloc.state === 'ready'", timeout=30_000)
            summary = page.text_content("#summary")
            page.set_input_files("#file", str(photo))
            page.click("#go")
            _wait_for(page, "window.visloc.state === 'answered'", timeout=60_000)
            drawn = page.evaluate("window.visloc.drawn")
            pixel = None
            if "camera" in drawn:
                u, v = (round(c) for c in drawn["camera"])
                pixel = page.evaluate(
                    "Array.from(document.getElementById('map').getContext('2d')"
                    f".getImageData({u}, {v}, 1, 1).data)"
                )
            _wait_for(
                page,
                "document.getElementById('view').complete && "
                "document.getElementById('view').naturalWidth > 0",
                timeout=30_000,
            )
            shown = {
                "url": page.url,
                "stored_key": page.evaluate("sessionStorage.getItem('visloc-api-key')"),
                "summary": summary,
                "status": page.text_content("#status"),
                "view": page.text_content("#viewname"),
                "timings": page.locator("#timings tr").count(),
                "drawn": drawn,
                "pixel": pixel,
                # Asking without the key first is how the page learns it needs one.
                "errors": [e for e in errors if not (key and "status of 401" in e)],
            }
            page.screenshot(path=str(screenshot), full_page=True)
            return shown
        finally:
            browser.close()


def test_the_page_shows_where_the_photo_was_taken(wall_server, tmp_path):
    rgb, _ = render_wall(wall_texture(), look_pose((0.1, 0.05, 0.15), 1.5))
    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    shown = _locate_in_browser(wall_server.url, photo, tmp_path / "page.png", wall_server.key)
    assert "5 views" in shown["summary"] and "recorded poses" in shown["summary"]
    # The key is kept in the session, never in the URL.
    assert shown["stored_key"] == wall_server.key and "key" not in shown["url"]
    assert shown["status"].startswith("You are in"), shown["status"]
    drawn = shown["drawn"]
    assert "camera" in drawn and "view" in drawn
    # The estimated camera is drawn in red where the page says it is.
    red, green, blue, _ = shown["pixel"]
    assert red > 180 and green < 60 and blue < 60, shown["pixel"]
    # The map cameras stand on a line at z = 0 looking along +z; the photo was taken 0.15 m in
    # front of it, looking the same way: on the top view the camera is off the line on the
    # side its heading arrow points to.
    du, dv = drawn["heading"]
    v, line_v = drawn["camera"][1], drawn["view"][1]
    assert abs(du * du + dv * dv - 1.0) < 1e-6 and abs(dv) > 0.95
    assert (v - line_v) * dv > 0 and abs(v - line_v) > 20
    assert shown["timings"] >= 3 and "The matched view, frames/" in shown["view"]
    assert shown["view"].endswith(".")
    assert (tmp_path / "page.png").stat().st_size > 10_000
    assert shown["errors"] == []


def test_the_page_words_ambiguous_answers_and_neighbouring_views_in_whole_sentences(wall_server):
    assert CHROMIUM, "chromium is not installed (make test installs it with apt-get)"
    from playwright.sync_api import sync_playwright

    ambiguous = {
        "status": "ambiguous",
        "places": [
            {"place": "hall", "score": 12.0},
            {"place": "lab", "score": 30.5},
            {"place": "lift", "score": 20.0},
        ],
    }
    nearby = {
        "status": "localized",
        "place": "lab",
        "view": {"image": "a.jpg", "place": "hall"},
        "details": {"place_note": "the camera's pose stands in lab"},
    }
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page()
            page.goto(wall_server.url)
            said = page.evaluate(f"describe({json.dumps(ambiguous)})")
            caption = page.evaluate(f"viewCaption({json.dumps(nearby)})")
            hidden = page.evaluate("document.getElementById('camera').hidden")
        finally:
            browser.close()
    # The places by score, best first, in one sentence.
    assert said == (
        "Not sure where you are: perhaps lab (30.5), lift (20.0) or hall (12.0). "
        "Take another photo."
    )
    assert caption == (
        "The matched view, a.jpg, was taken in hall; you are in lab, next to it "
        "(the camera's pose stands in lab)."
    )
    assert hidden  # the camera's preview shows only while following


@pytest.mark.data
def test_the_page_locates_a_real_frame(kitchen_server, shared_data, tmp_path):
    # Frame 110: between the map's frames 100 and 120, in the mapped first pass.
    photo = shared_data / "7scenes-redkitchen" / "frames" / "frame-000110.color.jpg"
    shown = _locate_in_browser(kitchen_server.url, photo, tmp_path / "page.png")
    assert "20 views" in shown["summary"]
    assert shown["status"].startswith("You are in") and "camera pose" in shown["status"]
    assert "frame-000100" in shown["view"] or "frame-000120" in shown["view"], shown["view"]
    red, green, blue, _ = shown["pixel"]
    assert red > 180 and green < 60 and blue < 60
    # Drawn between the two map frames either side of it on the top view.
    camera = np.array(shown["drawn"]["camera"])
    assert np.linalg.norm(camera - np.array(shown["drawn"]["view"])) < 60
    assert shown["errors"] == []


def write_y4m(frames: list, path, fps: int) -> None:
    """Colour frames as a Y4M video (4:2:0), what chromium's fake camera plays in a loop."""
    first = cv2.imread(str(frames[0]))
    height, width = first.shape[:2]
    with open(path, "wb") as out:
        out.write(f"YUV4MPEG2 W{width} H{height} F{fps}:1 Ip A1:1 C420jpeg\n".encode())
        for frame in frames:
            out.write(b"FRAME\n")
            out.write(cv2.cvtColor(cv2.imread(str(frame)), cv2.COLOR_BGR2YUV_I420).tobytes())


@pytest.mark.data
def test_follow_me_draws_the_trail_of_a_camera_stream(kitchen_server, shared_data, tmp_path):
    # The second pass (frames 400-799, every 8th) as the camera, tracked against the map of
    # the first pass: every point of the trail lies near the recorded trajectory.
    assert CHROMIUM, "chromium is not installed (make test installs it with apt-get)"
    from playwright.sync_api import sync_playwright

    scene = shared_data / "7scenes-redkitchen" / "frames"
    frames = [scene / f"frame-{k:06d}.color.jpg" for k in range(400, 800, 8)]
    truth = np.array([np.loadtxt(str(f).replace("color.jpg", "pose.txt"))[:3, 3] for f in frames])
    video = tmp_path / "camera.y4m"
    write_y4m(frames, video, fps=2)
    camera = [
        "--no-sandbox",
        "--use-fake-ui-for-media-stream",
        "--use-fake-device-for-media-stream",
        f"--use-file-for-fake-video-capture={video}",
    ]
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=camera)
        try:
            context = browser.new_context(viewport={"width": 800, "height": 1000})
            context.grant_permissions(["camera"])
            page = context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto(kitchen_server.url)
            _wait_for(page, "window.visloc.state === 'ready'", timeout=30_000)
            page.click("#follow")
            _wait_for(page, "window.visloc.trail.length >= 16", timeout=120_000)
            preview = page.is_visible("#camera")
            pieces = page.evaluate("window.visloc.trailPieces")
            trail, smoothed = page.evaluate(
                "(() => { const a = window.visloc.tracked;"
                " return [window.visloc.trail.slice(), a.trail ? project(a.trail) : null];"
                " })()"
            )
            trail = np.array(trail)
            recorded = np.array(page.evaluate(f"{truth.tolist()}.map(p => project(p))"))
            status = page.text_content("#status")
            page.screenshot(path=str(tmp_path / "follow.png"), full_page=True)
            page.click("#follow")
            _wait_for(page, "window.visloc.state === 'ready'", timeout=30_000)
            stopped_preview = page.is_visible("#camera")
        finally:
            browser.close()
    # The camera's preview shows while following, and the trail is drawn in pieces.
    assert preview and not stopped_preview and pieces >= 1
    nearest = np.linalg.norm(trail[:, None, :] - recorded[None, :, :], axis=2).min(axis=1)
    assert np.all(nearest < 0.25), nearest
    # Drawn through the tracker's smoothed positions (frame.trail), not its raw poses: the
    # last point is the last frame's trail position (where that frame was localized).
    assert smoothed is None or np.allclose(trail[-1], smoothed)
    # The trail moves along the trajectory (the camera walks several metres in the clip).
    assert np.linalg.norm(trail.max(axis=0) - trail.min(axis=0)) > 0.3
    assert status.startswith(("Following you", "Not sure")), status
    assert errors == []
    metrics = httpx.get(f"{kitchen_server.url}/metrics").text
    assert "visloc_sessions 0.0" in metrics  # Stop closed the session


def test_the_follow_me_period_comes_from_the_address_within_bounds(wall_server):
    assert CHROMIUM, "chromium is not installed (make test installs it with apt-get)"
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page()
            periods = {}
            for asked in ("", "?every=250", "?every=5", "?every=abc", "?every=99999"):
                page.goto(wall_server.url + "/" + asked)
                periods[asked] = page.evaluate("window.visloc.frameMs")
        finally:
            browser.close()
    assert periods == {
        "": 500,
        "?every=250": 250,
        "?every=5": 500,
        "?every=abc": 500,
        "?every=99999": 10000,
    }
