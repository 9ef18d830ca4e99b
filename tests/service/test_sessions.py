"""Tracking sessions over HTTP on a real server: a corridor stream tracked frame by frame,
the session bounds, bad frames and the TTL."""

from __future__ import annotations

import time

import httpx
import pytest

from tests.service.conftest import running_server
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map
from visloc.store import MapStore

pytestmark = pytest.mark.data


@pytest.fixture(scope="module")
def corridor_db(shared_data, tmp_path_factory):
    db = tmp_path_factory.mktemp("sessions") / "map.db"
    with MapStore.open(str(db), create=True) as store, LocalExecutor(0) as executor:
        dataset = read_dataset("sequence", shared_data / "corridor" / "ref")
        build_map(dataset, store, executor, name="corridor")
    return db


def send(client, url, session, path, stamp):
    files = {"image": (path.name, path.read_bytes(), "image/jpeg")}
    return client.post(f"{url}/sessions/{session}/frames", files=files, data={"timestamp": stamp})


def test_a_stream_is_tracked_through_a_session(corridor_db, shared_data, tmp_path):
    frames = sorted((shared_data / "corridor" / "query").glob("*.jpg"))[:40]
    with (
        running_server(corridor_db, "--workers", "2", log=tmp_path / "log") as server,
        httpx.Client(timeout=60) as client,
    ):
        opened = client.post(f"{server.url}/sessions")
        assert opened.status_code == 201, opened.text
        session = opened.json()["session"]
        assert opened.json()["state_bytes"] == 4 * 11 * 111 + 64 + 2 * 128 + 48  # poses, trail
        answers = []
        for k, path in enumerate(frames):
            reply = send(client, server.url, session, path, str(float(k)))
            assert reply.status_code == 200, reply.text
            answers.append(reply.json())
        assert answers[0]["status"] == "initializing"
        right = [
            a["view"] is not None and abs(int(a["view"][:7]) - k) <= 2
            for k, a in enumerate(answers)
        ]
        localized = [a["status"] == "localized" for a in answers]
        # The same stream through the Python API: 0.85 right, 0.76 localized over all 111.
        assert sum(right[10:]) >= 24 and sum(localized) >= 20
        assert all(r for r, loc in zip(right, localized, strict=True) if loc) or (
            sum(r for r, loc in zip(right, localized, strict=True) if loc) >= 0.9 * sum(localized)
        )
        # Bad frames answer their error; the belief carries on as it was.
        before = send(client, server.url, session, frames[-1], "100").json()
        bad = client.post(
            f"{server.url}/sessions/{session}/frames",
            files={"image": ("x.jpg", b"\xff\xd8 truncated", "image/jpeg")},
            data={"timestamp": "101"},
        )
        assert bad.status_code == 422 and bad.json()["error"] == "ImageError"
        late = send(client, server.url, session, frames[-1], "5")
        # A conflict with the stream so far (409), not a bad value.
        assert late.status_code == 409 and "out of time order" in late.json()["detail"]
        nan = send(client, server.url, session, frames[-1], "nan")
        assert nan.status_code == 422
        for odometry, said in (("nan", "finite"), ("0.5", "poses"), ("-1", "odometry")):
            files = {"image": ("f.jpg", frames[-1].read_bytes(), "image/jpeg")}
            data = {"timestamp": "101", "odometry": odometry}
            moved = client.post(f"{server.url}/sessions/{session}/frames", files=files, data=data)
            assert moved.status_code == 422 and said in moved.json()["detail"], moved.text
        again = send(client, server.url, session, frames[-1], "102").json()
        assert again["frame"] == before["frame"] + 1
        metrics = client.get(f"{server.url}/metrics").text
        assert "visloc_sessions 1.0" in metrics
        assert 'visloc_tracked_frames_total{status="localized"}' in metrics
        assert client.delete(f"{server.url}/sessions/{session}").status_code == 204
        gone = send(client, server.url, session, frames[0], "200")
        assert gone.status_code == 404 and gone.json()["error"] == "SessionNotFound"
        assert client.delete(f"{server.url}/sessions/{session}").status_code == 404
        assert client.post(f"{server.url}/sessions/not-an-id/frames").status_code == 422


def test_sessions_are_bounded_and_freed_after_their_ttl(corridor_db, shared_data, tmp_path):
    frame = sorted((shared_data / "corridor" / "query").glob("*.jpg"))[0]
    options = ("--workers", "1", "--sessions-per-key", "2", "--max-sessions", "3")
    # The tracker's options go with the service's --set, checked before it serves.
    options += ("--set", "tracking.localized_mass=0.7", "--set", "decision.top_k=3")
    with (
        running_server(corridor_db, *options, "--session-ttl", "2", log=tmp_path / "log") as server,
        httpx.Client(timeout=60) as client,
    ):
        first = client.post(f"{server.url}/sessions").json()["session"]
        client.post(f"{server.url}/sessions")
        refused = client.post(f"{server.url}/sessions")
        assert refused.status_code == 429 and refused.headers["retry-after"] == "2"
        assert refused.json()["error"] == "TooManySessions"
        time.sleep(2.5)
        assert send(client, server.url, first, frame, "0").status_code == 404
        assert "visloc_sessions 0.0" in client.get(f"{server.url}/metrics").text
        assert client.post(f"{server.url}/sessions").status_code == 201


def test_a_bad_tracking_option_stops_the_service_before_it_serves(corridor_db):
    from tests.test_cli import assert_clean_failure, visloc

    run = visloc("serve", "--db", str(corridor_db), "--set", "tracking.window=-1")
    assert_clean_failure(run, 2, "tracking.window")
