"""Map shards in actors on a real multi-node Ray cluster (three nodes on loopback, started
once for the module): answers identical to the local executor, shards spread over nodes,
a killed shard restarted, a shard gone for good a clear error, images added reaching only
the shard that owns them."""

import os
import signal
import time

import pytest

from tests.synthetic import (
    look_pose,
    random_homography,
    render_wall,
    textured_scene,
    wall_texture,
    warped_view,
    write_places,
    write_rgbd_frames,
)
from visloc.engine import LocalExecutor
from visloc.errors import ServiceError
from visloc.io.layouts import read_dataset
from visloc.mapping.build import IndexRequest, build_map
from visloc.mapping.update import add_images, remove_images
from visloc.methods import configure, get_method
from visloc.store import MapStore

ray = pytest.importorskip("ray", reason="the ray package is not installed")
from ray.cluster_utils import Cluster  # noqa: E402

from visloc.methods.placevote.ray_shards import shard_status, stop_shards, sync_shards  # noqa: E402

INDEX = [IndexRequest(get_method("visloc").indexer, get_method("visloc").indexer.options)]


@pytest.fixture(scope="module")
def cluster():
    """A head and two more nodes, one CPU each, as separate raylets on this machine."""
    nodes = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "object_store_memory": 80 * 2**20},
    )
    for _ in range(2):
        nodes.add_node(num_cpus=1, object_store_memory=80 * 2**20)
    nodes.wait_for_nodes()
    ray.init(address=nodes.address, namespace="visloc", log_to_driver=False)
    yield nodes
    ray.shutdown()
    nodes.shutdown()


def _build(root, dataset, name, layout="folders"):
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset(layout, dataset), store, ex, name=name, indexes=INDEX)
    return str(root / "m.db")


def _localizers(db, name, cluster, shards):
    with MapStore.open(db) as store:
        local_map = store.load_map(name, features="lazy")
        front_end_map = store.load_map(name, features="none", artefacts=False)
    local = configure("visloc").create()
    local.prepare(local_map)
    sharded = configure(
        "visloc",
        ["executor.kind=ray", f"executor.ray_address={cluster.address}", f"shards.count={shards}"],
    ).create()
    sharded.prepare(front_end_map)
    return local, sharded


def _same(local, sharded, rgb, camera=None):
    a, b = local.locate(rgb, camera).to_dict(), sharded.locate(rgb, camera).to_dict()
    a.pop("timings")
    b.pop("timings")
    assert a == b
    return a


def _room_query(room):
    scene = textured_scene(100 + room)
    return warped_view(scene, random_homography(77 + room, scene.shape[:2], 1.5))


@pytest.fixture(scope="module")
def rooms(cluster, tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    write_places(root / "data", n_places=4, views=3)
    db = _build(root, root / "data", "rooms")
    local, sharded = _localizers(db, "rooms", cluster, 3)
    yield db, local, sharded
    stop_shards(cluster.address, "rooms")


def test_sharded_answers_equal_the_local_ones(rooms):
    _, local, sharded = rooms
    statuses = [_same(local, sharded, _room_query(room))["status"] for room in range(4)]
    statuses.append(_same(local, sharded, textured_scene(999))["status"])
    assert statuses == ["localized"] * 4 + ["not_found"]
    # The front end holds no features: every image is owned by exactly one shard.
    assert sorted(sharded.prepared.search.owner) == sorted(local.prepared.images)
    assert len(set(sharded.prepared.search.owner.values())) == 3


def test_shards_spread_over_the_nodes_and_report_their_work(rooms, cluster):
    _, _, sharded = rooms
    sharded.locate(_room_query(0))
    shards = shard_status(cluster.address, "rooms")
    assert [s["name"].split(":")[-1] for s in shards] == ["1/3", "2/3", "3/3"]
    assert sum(s["images"] for s in shards) == 12
    assert len({s["node"] for s in shards}) == 3
    assert all(s["queries"] >= 1 and s["feature_bytes"] > 0 and s["rss_bytes"] > 0 for s in shards)


def test_a_second_front_end_attaches_to_the_same_shards(rooms, cluster):
    db, local, _ = rooms
    before = {s["name"]: s["pid"] for s in shard_status(cluster.address, "rooms")}
    _, again = _localizers(db, "rooms", cluster, 3)
    _same(local, again, _room_query(2))
    after = {s["name"]: s["pid"] for s in shard_status(cluster.address, "rooms")}
    assert after == before


def test_a_killed_shard_is_restarted_and_the_query_answered(rooms, cluster):
    _, local, sharded = rooms
    victim = shard_status(cluster.address, "rooms")[1]
    os.kill(victim["pid"], signal.SIGKILL)
    _same(local, sharded, _room_query(1))
    restarted = shard_status(cluster.address, "rooms")[1]
    assert restarted["pid"] != victim["pid"] and restarted["images"] == victim["images"]


def test_a_shard_gone_for_good_is_a_clear_error_not_a_hang(tmp_path, cluster):
    write_places(tmp_path / "data", n_places=2, views=2)
    db = _build(tmp_path, tmp_path / "data", "gone")
    _, sharded = _localizers(db, "gone", cluster, 2)
    stop_shards(cluster.address, "gone")
    started = time.monotonic()
    with pytest.raises(ServiceError, match="map 'gone': a shard is down"):
        sharded.locate(_room_query(0))
    assert time.monotonic() - started < 30
    # The next front end to attach starts the shards anew.
    local, again = _localizers(db, "gone", cluster, 2)
    _same(local, again, _room_query(0))
    stop_shards(cluster.address, "gone")


def test_images_added_reach_only_the_shard_that_owns_them(tmp_path, cluster):
    write_places(tmp_path / "first", n_places=3, views=2)
    write_places(tmp_path / "second", n_places=3, views=3)
    for place in ("room-0", "room-1"):  # the second set: one new view, of room-2
        for path in (tmp_path / "second" / place).iterdir():
            path.unlink()
        (tmp_path / "second" / place).rmdir()
    for path in sorted((tmp_path / "second" / "room-2").iterdir())[:2]:
        path.unlink()
    db = _build(tmp_path, tmp_path / "first", "grown")
    _, running = _localizers(db, "grown", cluster, 2)
    before = {s["name"]: s for s in shard_status(cluster.address, "grown")}
    with MapStore.open(db) as store, LocalExecutor(2) as ex:
        add_images(store, "grown", read_dataset("folders", tmp_path / "second"), ex)
    synced = sync_shards(cluster.address, "grown")
    assert sorted(r["loaded"] for r in synced) == [0, 1]
    assert sum(r["images"] for r in synced) == 7
    after = {s["name"]: s for s in shard_status(cluster.address, "grown")}
    assert {n: s["pid"] for n, s in after.items()} == {n: s["pid"] for n, s in before.items()}
    local, sharded = _localizers(db, "grown", cluster, 2)
    for room in range(3):
        assert _same(local, sharded, _room_query(room))["place"] == f"room-{room}"
    # A front end attached before the add follows: it reads the map's metadata again.
    assert len(running.prepared.images) == 6
    for room in range(3):
        _same(local, running, _room_query(room))
    assert len(running.prepared.images) == 7
    stop_shards(cluster.address, "grown")


def test_images_removed_then_synced_leave_the_shards(tmp_path, cluster):
    write_places(tmp_path / "data", n_places=3, views=2)
    db = _build(tmp_path, tmp_path / "data", "shrunk")
    _, running = _localizers(db, "shrunk", cluster, 2)
    with MapStore.open(db) as store:
        remove_images(store, "shrunk", places=["room-0"])
    synced = sync_shards(cluster.address, "shrunk")
    assert sum(r["images"] for r in synced) == 4
    # The 2 removed images are dropped; a removal can move later images to another shard
    # (the partition runs in id order), and each moved one is read where it now belongs.
    dropped, loaded = (sum(r[k] for r in synced) for k in ("dropped", "loaded"))
    assert dropped - 2 == loaded >= 0
    # A front end attached before the removal answers as a fresh one on the smaller map.
    with MapStore.open(db) as store:
        local = configure("visloc").create()
        local.prepare(store.load_map("shrunk", features="lazy"))
    for room in range(3):
        answer = _same(local, running, _room_query(room))
        assert answer["place"] != "room-0"
    stop_shards(cluster.address, "shrunk")


def test_metric_poses_from_shards_equal_the_local_ones(tmp_path, cluster):
    poses = [look_pose((0.15 * k - 0.3, 0.0, 0.0), 3.0 * k - 6) for k in range(5)]
    root = write_rgbd_frames(tmp_path / "scene", poses)
    db = _build(tmp_path, root, "wall", layout="7scenes")
    local, sharded = _localizers(db, "wall", cluster, 3)
    rgb, _ = render_wall(wall_texture(), look_pose((0.05, 0.05, 0.2), -1.0))
    answer = _same(local, sharded, rgb)
    assert answer["camera_pose"] is not None and answer["camera_pose"]["inliers"] >= 30
    stop_shards(cluster.address, "wall")


def test_real_7scenes_cross_pass_queries_equal_the_local_ones(shared_data, tmp_path, cluster):
    from visloc.io.images import load_image
    from visloc.io.layouts.sevenscenes import SevenScenesOptions

    scene = shared_data / "7scenes-redkitchen"
    if not scene.is_dir():
        pytest.skip(f"no 7-Scenes red kitchen at {scene}")
    # The half map of docs/results.md: every 10th of frames 0-399, colour focal 518.2.
    options = SevenScenesOptions(stride=10, until=400, focal=518.2)
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("7scenes", scene, options), store, ex, name="half", indexes=INDEX)
    local, sharded = _localizers(str(tmp_path / "m.db"), "half", cluster, 3)
    frames = sorted((scene / "frames").glob("frame-*.color.jpg"))[400:800:80]
    poses = [_same(local, sharded, load_image(f))["camera_pose"] for f in frames]
    assert sum(p is not None for p in poses) >= 4
    stop_shards(cluster.address, "half")


def test_a_front_end_picks_the_neighbourhood_as_a_local_localizer_does(
    shared_data, tmp_path, cluster
):
    from visloc.io.images import load_image

    corridor = shared_data / "corridor" / "ref"
    if not corridor.is_dir():
        pytest.skip(f"no corridor images at {corridor}")
    db = _build(tmp_path, corridor, "corridor", layout="sequence")
    local, sharded = _localizers(db, "corridor", cluster, 2)
    # The front end holds neither features nor the index: it reads the inverted file once
    # and measures the same likeness (3 hops at 2x; the image-count rule alone gives 2).
    assert local.likeness == sharded.likeness
    assert local.likeness.radius(2.0) == 3
    query = sorted((shared_data / "corridor" / "query").iterdir())[40]
    _same(local, sharded, load_image(query))
    stop_shards(cluster.address, "corridor")


def test_a_build_on_the_cluster_serves_like_a_local_build(tmp_path, cluster):
    from visloc.engine import create_executor

    write_places(tmp_path / "data", n_places=3, views=2)
    dataset = read_dataset("folders", tmp_path / "data")
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store:
        executor = create_executor("ray", address=cluster.address)
        build_map(dataset, store, executor, name="built", indexes=INDEX)
        executor.close()  # it joined the cluster: the cluster stays up
    local_db = _build(tmp_path / "local", tmp_path / "data", "built")
    with MapStore.open(local_db) as a, MapStore.open(str(tmp_path / "m.db")) as b:
        assert (
            a.load_artefact("built", "visloc", "index")[0]
            == b.load_artefact("built", "visloc", "index")[0]
        )
    local, _ = _localizers(local_db, "built", cluster, 2)
    _, sharded = _localizers(str(tmp_path / "m.db"), "built", cluster, 2)
    for room in range(3):
        assert _same(local, sharded, _room_query(room))["place"] == f"room-{room}"
    assert ray.is_initialized()
    stop_shards(cluster.address, "built")


def test_a_shard_reads_its_database_from_its_environment(tmp_path, monkeypatch):
    """The URL (and any password in it) reaches a shard through its runtime environment, not
    its arguments, which Ray shows in its dashboard and state API."""
    from visloc.methods.placevote.ray_shards import RayShard

    write_places(tmp_path / "data", n_places=2, views=2)
    db = _build(tmp_path, tmp_path / "data", "rooms")
    monkeypatch.setenv("VISLOC_DB", db)
    shard = RayShard("rooms", 0, 1, 64)
    assert sorted(shard.owned().tolist()) == [1, 2, 3, 4]
    monkeypatch.delenv("VISLOC_DB")
    with pytest.raises(KeyError):
        RayShard("rooms", 0, 1, 64)
