import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO
from tests.synthetic import write_image, write_places
from visloc.engine import LocalExecutor
from visloc.errors import DatasetError, ImageError
from visloc.features.options import FeatureSettings
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map
from visloc.store import MapStore


def test_build_stores_places_images_and_features(tmp_path, db_target):
    write_places(tmp_path / "data", n_places=3, views=2)
    write_image(tmp_path / "data" / "room-1" / "blank.png", np.full((120, 160, 3), 90, np.uint8))
    dataset = read_dataset("folders", tmp_path / "data")
    seen = []
    with MapStore.open(db_target, create=True) as store, LocalExecutor(2) as executor:
        summary = build_map(
            dataset,
            store,
            executor,
            name="rooms",
            progress=lambda done, total: seen.append((done, total)),
        )
        data = store.load_map("rooms")
    assert (summary.places, summary.images) == (3, 6)
    assert summary.skipped == [{"image": "room-1/blank.png", "reason": "0 features < 25"}]
    assert seen[-1] == (7, 7)
    assert sorted(data.place_name(i.place_id) for i in data.images) == [
        "room-0",
        "room-0",
        "room-1",
        "room-1",
        "room-2",
        "room-2",
    ]
    assert summary.features == sum(len(f) for f in data.features.values())
    assert FeatureSettings.from_dict(data.info.feature_options) == FeatureSettings()


def test_corrupt_image_stops_the_build_and_writes_nothing(tmp_path):
    write_places(tmp_path / "data", n_places=2, views=2)
    (tmp_path / "data" / "room-0" / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0garbage")
    dataset = read_dataset("folders", tmp_path / "data")
    db = str(tmp_path / "m.db")
    with MapStore.open(db, create=True) as store, LocalExecutor(2) as executor:
        # The error names the image and the way to build without it.
        with pytest.raises(ImageError, match=r"broken\.jpg.*--skip-bad"):
            build_map(dataset, store, executor, name="rooms")
        assert store.list_maps() == []
        summary = build_map(dataset, store, executor, name="rooms", skip_bad_images=True)
    assert [s["image"] for s in summary.skipped] == ["room-0/broken.jpg"]
    assert "broken.jpg" not in summary.skipped[0]["reason"]  # named once, beside it
    assert summary.images == 4


def test_nothing_usable_is_an_error(tmp_path):
    write_image(tmp_path / "data" / "a" / "flat.png", np.full((50, 50, 3), 7, np.uint8))
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(1) as ex:
        with pytest.raises(DatasetError, match="nothing to build"):
            build_map(read_dataset("folders", tmp_path / "data"), store, ex, name="x")
        assert store.list_maps() == []


KILLER = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    from visloc.engine import LocalExecutor
    from visloc.io.layouts import read_dataset
    from visloc.mapping.build import IndexRequest, build_map
    from visloc.store import MapStore

    class DieWhileWriting:
        # Called inside the write transaction, after every image row is inserted.
        key = "test"
        options = None
        def per_image(self, options):
            return {}
        def places(self, dataset, extras, options):
            return None
        def build(self, source, options, progress=None):
            assert len(source.images) == 6
            os.kill(os.getpid(), signal.SIGKILL)

    def die_extracting(done, total):
        if done == 4:
            os.kill(os.getpid(), signal.SIGKILL)

    store = MapStore.open(sys.argv[1], create=True)
    kill_while_writing = sys.argv[4] == "writing"
    with LocalExecutor(1) as executor:
        build_map(read_dataset("folders", Path(sys.argv[2])), store, executor, name=sys.argv[3],
                  replace=True, progress=None if kill_while_writing else die_extracting,
                  indexes=[IndexRequest(DieWhileWriting(), None)] if kill_while_writing else None)
""")


def test_kill_mid_build_leaves_the_database_as_it_was(tmp_path, db_target):
    write_places(tmp_path / "data", n_places=3, views=2)
    dataset = read_dataset("folders", tmp_path / "data")
    with MapStore.open(db_target, create=True) as store, LocalExecutor(2) as executor:
        build_map(dataset, store, executor, name="old")
    # A fresh map and a replacement of the existing one, killed while writing rows inside the
    # transaction; and a fresh one killed while extracting features, before it.
    for name, phase in [("new", "writing"), ("old", "writing"), ("new", "extracting")]:
        run = subprocess.run(
            [sys.executable, "-c", KILLER, db_target, str(tmp_path / "data"), name, phase],
            cwd=REPO,
            capture_output=True,
            timeout=120,
        )
        assert run.returncode == -9, run.stderr.decode()
        with MapStore.open(db_target) as store:
            maps = store.list_maps()
            assert [m.name for m in maps] == ["old"]
            assert maps[0].n_images == 6
            assert len(store.load_map("old").features) == 6


def test_world_points_from_depth():
    from visloc.io.layouts import ImageRecord
    from visloc.mapping.extract import ExtractedImage, in_world, with_camera_points
    from visloc.types import Features

    K = np.array([[500.0, 0, 4], [0, 500.0, 3], [0, 0, 1]])
    depth = np.full((6, 8), 2000, np.uint16)
    depth[:, 6:] = 0  # no depth on the right edge
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 0.0, 0.0]
    rgb = np.zeros((6, 8, 3), np.uint8)
    rgb[3, 4] = (10, 20, 30)
    features = Features(
        np.array([[4, 3, 1, 0], [7, 3, 1, 0]], np.float32), np.zeros((2, 128), np.uint8)
    )
    camera = with_camera_points(features, rgb, depth, K)
    assert np.allclose(camera.points3d[0], [0.0, 0.0, 2.0])
    record = ImageRecord("a.png", Path("a.png"), "", 0)
    moved = in_world(ExtractedImage(record, camera), pose)
    out = moved.features
    assert np.allclose(out.points3d[0], [1.0, 0.0, 2.0])
    assert moved.record.pose is pose
    assert np.isnan(out.points3d[1]).all()
    assert out.colours[0].tolist() == [10, 20, 30]
