"""A real PostgreSQL server of the test's own, stopped while the service answers from it and
started again: every route that needs the database answers 503 with Retry-After and a message
that names no host, port, user or driver; the service answers again by itself once the
server is back."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.conftest import REPO, postgres_admin_url
from tests.service.conftest import build_rooms, free_port, running_server
from tests.synthetic import write_places

SCRIPT = REPO / "scripts" / "postgres.sh"


class OwnServer:
    """A PostgreSQL server in a folder of the test's, on a port of its own."""

    def __init__(self) -> None:
        port = free_port()
        # Under /tmp itself: the server runs as the postgres account, which cannot enter
        # pytest's private folders.
        self.data = Path(f"/tmp/visloc-pg-fault-{port}")
        self.env = {**os.environ, "VISLOC_PG_PORT": str(port), "VISLOC_PG_DATA": str(self.data)}

    def start(self) -> str:
        run = subprocess.run(
            ["bash", str(SCRIPT), "start"], env=self.env, capture_output=True, text=True
        )
        assert run.returncode == 0, run.stderr
        return run.stdout.strip()

    def stop(self) -> None:
        subprocess.run(["bash", str(SCRIPT), "stop"], env=self.env, check=True)

    def remove(self) -> None:
        self.stop()
        shutil.rmtree(self.data, ignore_errors=True)


@pytest.fixture(scope="module")
def database() -> Iterator[tuple[OwnServer, str]]:
    if postgres_admin_url() is None and not os.environ.get("CI"):
        pytest.skip("no PostgreSQL server binaries here (scripts/postgres.sh installs them)")
    server = OwnServer()
    url = server.start()
    try:
        yield server, url
    finally:
        server.remove()


def _locate(url: str, image: Path) -> httpx.Response:
    with image.open("rb") as sent:
        return httpx.post(
            f"{url}/locate", files={"image": ("q.png", sent, "image/png")}, timeout=30
        )


def _no_server_named(response: httpx.Response, database_url: str) -> None:
    port = database_url.rsplit(":", 1)[1].split("/")[0]
    text = response.text.lower()
    for leak in ("127.0.0.1", port, "postgres", "psycopg", "sqlalchemy", "connection refused"):
        assert leak not in text, (leak, response.text)


def test_a_database_that_goes_away_is_a_503_and_the_service_comes_back(database, tmp_path):
    server, url = database
    build_rooms(tmp_path, db=url)
    query = write_places(tmp_path / "queries", 1, 1)["room-0"][0]
    # No feature caches: every query reads the map's features from the database.
    options = ["--workers", "1", "--cache-mb", "0", "--set", "memory.matchable_cache_mb=0"]
    with running_server(url, *options, log=tmp_path / "server.log") as running:
        assert _locate(running.url, query).status_code == 200
        session = httpx.post(f"{running.url}/sessions").json()["session"]
        server.stop()
        try:
            answers = [_locate(running.url, query)]
            with query.open("rb") as sent:
                answers.append(
                    httpx.post(
                        f"{running.url}/sessions/{session}/frames",
                        files={"image": ("f.png", sent, "image/png")},
                        timeout=30,
                    )
                )
            for answer in answers:
                assert answer.status_code == 503, answer.text
                assert answer.headers["retry-after"] == "5"
                assert answer.json()["error"] == "DatabaseUnavailable"
                _no_server_named(answer, url)
            assert httpx.get(f"{running.url}/health").status_code == 200
        finally:
            server.start()
        deadline = time.monotonic() + 5.0
        while _locate(running.url, query).status_code != 200:
            assert time.monotonic() < deadline, "the service did not answer again within 5 s"
            time.sleep(0.2)
        assert "is not answering" in (tmp_path / "server.log").read_text()  # the detail, logged
        assert httpx.get(f"{running.url}/health").json()["pool"]["restarts"] == 0
