"""The page ``GET /`` in a real headless browser (Debian's chromium driven by Playwright): a
photo is picked, the answer comes back, the map's top view shows the estimated camera."""

from __future__ import annotations

import shutil

import cv2
import pytest

from tests.methods.test_asift3d import MAP_POSES
from tests.service.conftest import running_server
from tests.synthetic import look_pose, render_wall, wall_texture, write_rgbd_frames
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map
from visloc.store import MapStore

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def wall_server(tmp_path_factory):
    root = tmp_path_factory.mktemp("page")
    scene = write_rgbd_frames(root / "scene", MAP_POSES)
    db = root / "map.db"
    with MapStore.open(str(db), create=True) as store, LocalExecutor(2) as executor:
        build_map(read_dataset("7scenes", scene), store, executor, name="wall")
    with running_server(db, "--workers", "1", log=root / "server.log") as running:
        yield running


def test_the_page_shows_where_the_photo_was_taken(wall_server, tmp_path):
    # The page test needs the browser: `make test` installs Debian's chromium.
    assert CHROMIUM, "chromium is not installed (make test installs it with apt-get)"
    from playwright.sync_api import sync_playwright

    rgb, _ = render_wall(wall_texture(), look_pose((0.1, 0.05, 0.15), 1.5))
    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 800, "height": 1000})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(wall_server.url)
            page.wait_for_function("window.visloc.state === 'ready'", timeout=30_000)
            assert "5 views" in page.text_content("#summary")
            page.set_input_files("#file", str(photo))
            page.click("#go")
            page.wait_for_function("window.visloc.state === 'answered'", timeout=60_000)
            status = page.text_content("#status")
            assert status.startswith("You are in"), status
            drawn = page.evaluate("window.visloc.drawn")
            assert "camera" in drawn and "view" in drawn
            # The estimated camera is drawn in red where the page says it is.
            u, v = drawn["camera"]
            pixel = page.evaluate(
                f"Array.from(document.getElementById('map').getContext('2d')"
                f".getImageData({round(u)}, {round(v)}, 1, 1).data)"
            )
            assert pixel[0] > 180 and pixel[1] < 60 and pixel[2] < 60, pixel
            # The map cameras stand on a line at z = 0 looking along +z; the photo was taken
            # 0.15 m in front of it, looking the same way: on the top view the camera is off
            # the line on the side its heading arrow points to.
            du, dv = drawn["heading"]
            line_v = drawn["view"][1]
            assert abs(du * du + dv * dv - 1.0) < 1e-6 and abs(dv) > 0.95
            assert (v - line_v) * dv > 0 and abs(v - line_v) > 20
            page.wait_for_function(
                "document.getElementById('view').complete && "
                "document.getElementById('view').naturalWidth > 0",
                timeout=30_000,
            )
            assert page.locator("#timings tr").count() >= 3
            page.screenshot(path=str(tmp_path / "page.png"), full_page=True)
            assert (tmp_path / "page.png").stat().st_size > 10_000
            assert errors == []
        finally:
            browser.close()
