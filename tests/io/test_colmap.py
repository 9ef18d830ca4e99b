"""COLMAP models out and in: a map exported as a text model reads in pycolmap with the same
poses, its points merged into tracks across the views, and imported back (``--layout
colmap``) gives the same 3-D map."""

from __future__ import annotations

import numpy as np
import pytest

from tests.io.test_tum import _build
from tests.methods.test_asift3d import MAP_POSES
from tests.synthetic import RGBD_K, WALL_Z, write_places, write_rgbd_frames
from visloc.engine import LocalExecutor
from visloc.errors import DatasetError
from visloc.io.layouts import read_dataset
from visloc.io.layouts.colmap import ColmapOptions
from visloc.mapping.build import build_map
from visloc.mapping.export import export_model
from visloc.mapping.tracks import TrackOptions
from visloc.store import MapStore


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    root = tmp_path_factory.mktemp("colmap")
    seven = write_rgbd_frames(root / "seven", MAP_POSES)
    return root, seven, _build("7scenes", seven, None, root / "map.db")


def test_an_exported_map_reads_in_pycolmap(wall):
    import pycolmap

    root, _, map_data = wall
    written = export_model(map_data, root / "model")
    model = pycolmap.Reconstruction(str(root / "model"))
    assert model.num_reg_images() == 5 and written["cameras"] == model.num_cameras() == 1
    assert model.num_points3D() == written["points3D"] > 0
    # Five views of one wall: the points they share are one point each, seen by all five
    # where all see it (measured mean track length 3.2).
    assert model.compute_mean_track_length() == pytest.approx(
        written["mean_track_length"], abs=1e-3
    )
    assert written["mean_track_length"] >= 3.0
    assert max(len(p.track.elements) for p in model.points3D.values()) == 5
    image = model.find_image_with_name(map_data.images[2].name)
    camera = model.camera(image.camera_id)
    cam_from_world = np.vstack([np.asarray(image.cam_from_world().matrix()), [0, 0, 0, 1]])
    np.testing.assert_allclose(np.linalg.inv(cam_from_world), map_data.images[2].pose, atol=1e-9)
    # Every observed point projects near its keypoint (COLMAP's pixel centres at +0.5), by
    # the error its ERROR column says (COLMAP's own computation of it agrees).
    features = map_data.features[map_data.images[2].id]
    for k, point in [(k, p) for k, p in enumerate(image.points2D) if p.has_point3D()][:50]:
        xyz = model.point3D(point.point3D_id).xyz
        in_camera = cam_from_world[:3, :3] @ xyz + cam_from_world[:3, 3]
        projected = np.asarray(camera.img_from_cam(in_camera))
        assert np.linalg.norm(projected - 0.5 - features.keypoints[k, :2]) <= 4.0
    written_errors = {p: point.error for p, point in model.points3D.items()}
    model.update_point_3d_errors()
    for p, point in model.points3D.items():
        assert point.error == pytest.approx(written_errors[p], abs=1e-3)


def test_an_imported_model_gives_the_same_3d_map(wall):
    root, seven, original = wall
    # Every point kept, those one view sees too: the same 3-D map comes back, each point
    # where the views that share it put it: within the tracks' 4 px of each view's own (2 cm
    # across the rays at the wall's 2.5 m; the rendered depth is exact along them).
    export_model(original, root / "roundtrip", TrackOptions(min_track_length=1))
    options = ColmapOptions(model=str(root / "roundtrip"))
    dataset = read_dataset("colmap", seven, options)
    assert [r.name for r in dataset.images] == sorted(i.name for i in original.images)
    imported = _build("colmap", seven, options, root / "imported.db")
    by_name = {i.name: i for i in original.images}
    across = TrackOptions().max_reprojection_px * WALL_Z / RGBD_K[0, 0]
    for image in imported.images:
        before = by_name[image.name]
        np.testing.assert_allclose(image.pose, before.pose, atol=1e-9)
        np.testing.assert_allclose(image.intrinsics, before.intrinsics, atol=1e-6)
        a, b = original.features[before.id], imported.features[image.id]
        np.testing.assert_array_equal(a.keypoints, b.keypoints)
        np.testing.assert_allclose(a.points3d, b.points3d, atol=across, equal_nan=True)


def test_bad_models_are_refused(tmp_path):
    with pytest.raises(DatasetError, match="holds no COLMAP model"):
        read_dataset("colmap", tmp_path)
    (tmp_path / "sparse").mkdir()
    (tmp_path / "sparse" / "images.txt").write_text("garbage\n")
    with pytest.raises(DatasetError):
        read_dataset("colmap", tmp_path)
    write_places(tmp_path / "rooms", n_places=2, views=2)
    with MapStore.open(str(tmp_path / "rooms.db"), create=True) as store, LocalExecutor() as ex:
        build_map(read_dataset("folders", tmp_path / "rooms"), store, ex, name="rooms")
        rooms = store.load_map()
    with pytest.raises(DatasetError, match="no poses to export"):
        export_model(rooms, tmp_path / "out")
