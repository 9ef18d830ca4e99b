"""`visloc serve --executor ray`: stateless front ends sharing one map's shards on a real
two-node Ray cluster, `visloc cluster status|sync|stop`, and a front end that starts its own
cluster."""

import json
import subprocess
import sys

import cv2
import httpx
import pytest

from tests.service.conftest import build_rooms, running_server
from tests.synthetic import random_homography, textured_scene, warped_view
from visloc.methods import configure
from visloc.store import MapStore

ray = pytest.importorskip("ray", reason="the ray package is not installed")
from ray.cluster_utils import Cluster  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    nodes = Cluster(
        initialize_head=True, head_node_args={"num_cpus": 1, "object_store_memory": 80 * 2**20}
    )
    nodes.add_node(num_cpus=1, object_store_memory=80 * 2**20)
    nodes.wait_for_nodes()
    yield nodes
    nodes.shutdown()


def _rgb(room: int):
    scene = textured_scene(100 + room)
    return warped_view(scene, random_homography(77 + room, scene.shape[:2], 1.5))


def _query(room: int) -> bytes:
    """The query as the PNG a client uploads (lossless: the same pixels as ``_rgb``)."""
    return cv2.imencode(".png", cv2.cvtColor(_rgb(room), cv2.COLOR_RGB2BGR))[1].tobytes()


def _locate(url: str, room: int) -> dict:
    reply = httpx.post(f"{url}/locate", files={"image": ("q.png", _query(room))}, timeout=120)
    assert reply.status_code == 200, reply.text
    answer = reply.json()
    answer.pop("timings")
    return answer


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "visloc", *args], capture_output=True, text=True, timeout=300
    )


def test_two_front_ends_share_the_shards(cluster, tmp_path):
    db = build_rooms(tmp_path)
    with MapStore.open(str(db)) as store:
        local = configure("visloc").create()
        local.prepare(store.load_map(features="lazy"))
    options = ["--executor", "ray", "--ray-address", cluster.address, "--shards", "2"]
    options += ["--workers", "1"]
    with (
        running_server(db, *options, log=tmp_path / "a.log") as first,
        running_server(db, *options, log=tmp_path / "b.log") as second,
    ):
        for room in range(3):
            expected = local.locate(_rgb(room)).to_dict()
            expected.pop("timings")
            assert _locate(first.url, room) == _locate(second.url, room) == expected
            assert expected["place"] == f"room-{room}"
        status = _cli("cluster", "status", "--ray-address", cluster.address, "--json")
        assert status.returncode == 0, status.stderr
        shards = json.loads(status.stdout)
        assert [s["name"].split(":")[-1] for s in shards] == ["1/2", "2/2"]
        assert sum(s["images"] for s in shards) == 9
        # Both front ends' queries reached the same two shards.
        assert sum(s["queries"] for s in shards) >= 9
        table = _cli("cluster", "status", "--ray-address", cluster.address)
        assert "rooms" in table.stdout and "2/2" in table.stdout
    stopped = _cli("cluster", "stop", "--ray-address", cluster.address, "--map", "rooms")
    assert stopped.returncode == 0 and "stopped 2 shard(s)" in stopped.stdout
    after = _cli("cluster", "status", "--ray-address", cluster.address, "--json")
    assert json.loads(after.stdout) == []


def test_a_front_end_starts_its_own_cluster(tmp_path):
    db = build_rooms(tmp_path)
    options = ["--executor", "ray", "--shards", "2", "--workers", "1"]
    with running_server(db, *options, log=tmp_path / "s.log") as server:
        assert _locate(server.url, 1)["place"] == "room-1"
        # A tracking session's frames go to the worker, whose localizer asks the shards.
        session = httpx.post(f"{server.url}/sessions", timeout=30).json()["session"]
        for k in range(3):
            frame = httpx.post(
                f"{server.url}/sessions/{session}/frames",
                files={"image": ("q.png", _query(1))},
                data={"timestamp": str(k)},
                timeout=120,
            )
            assert frame.status_code == 200, frame.text
        assert frame.json()["place"] == "room-1" and frame.json()["status"] == "localized"


def test_cluster_options_are_checked(tmp_path):
    db = build_rooms(tmp_path)
    wrong = _cli("serve", "--db", str(db), "--executor", "ray", "--method", "thesis-sift")
    assert wrong.returncode == 2
    assert wrong.stderr.strip() == (
        "error: --executor ray: method 'thesis-sift' does not run on a cluster"
    )
    unknown = _cli("serve", "--db", str(db), "--executor", "spark")
    assert unknown.returncode == 2 and "--executor must be 'local' or 'ray'" in unknown.stderr
    nowhere = _cli("cluster", "status", "--ray-address", "127.0.0.1:1")
    assert nowhere.returncode == 2 and nowhere.stderr.startswith("error: cannot start or reach")
    assert "Traceback" not in nowhere.stderr
