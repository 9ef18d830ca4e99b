"""A database password never stands on a command line (``ps`` shows those to every local
user) or in an error: the front end reads it from $VISLOC_DB, its workers are handed it by
environment, and every error that names the URL masks it."""

from __future__ import annotations

import subprocess

import httpx
import pytest
from sqlalchemy.engine import make_url

from tests.service.conftest import build_rooms, running_server

SECRET = "s3cret-pw-771"


@pytest.mark.postgres
def test_the_database_password_is_on_no_command_line(postgres_url, tmp_path):
    # The test server trusts loopback: the password is carried, never checked.
    url = make_url(postgres_url).set(password=SECRET).render_as_string(hide_password=False)
    build_rooms(tmp_path, db=url)
    with running_server(
        None, "--workers", "2", log=tmp_path / "server.log", env={"VISLOC_DB": url}
    ) as server:
        health = httpx.get(f"{server.url}/health").json()
        assert health["map"] == "rooms" and health["pool"]["workers"] == 2
        image = (tmp_path / "data" / "room-1" / "view-0.png").read_bytes()
        answer = httpx.post(f"{server.url}/locate", files={"image": ("q.png", image)}, timeout=60)
        assert answer.status_code == 200 and answer.json()["place"] == "room-1"
        commands = subprocess.run(
            ["ps", "-eo", "ppid=,args="], capture_output=True, text=True, check=True
        ).stdout
        workers = [
            line
            for line in commands.splitlines()
            if "visloc.service.worker" in line and int(line.split()[0]) == server.process.pid
        ]
        assert len(workers) == 2, commands
        assert SECRET not in commands and "--db" not in "".join(workers)
    assert SECRET not in (tmp_path / "server.log").read_text()


@pytest.mark.postgres
def test_a_password_typed_on_the_command_line_is_warned_about(postgres_url, tmp_path):
    url = make_url(postgres_url).set(password=SECRET).render_as_string(hide_password=False)
    build_rooms(tmp_path, db=url)
    log = tmp_path / "server.log"
    with running_server(url, "--workers", "1", log=log):
        pass
    text = log.read_text()
    assert "visible to other users in ps" in text and "VISLOC_DB" in text
    assert SECRET not in text
