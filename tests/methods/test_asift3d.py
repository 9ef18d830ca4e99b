"""asift-3d (and sift-3d) on a generated RGB-D scene: a textured wall seen from known poses."""

import numpy as np
import pytest

from tests.synthetic import (
    RGBD_K,
    look_pose,
    render_wall,
    textured_scene,
    wall_texture,
    write_rgbd_frames,
)
from visloc.engine import LocalExecutor
from visloc.errors import IncompatibleMapError
from visloc.geometry.places import rotation_angle_deg
from visloc.io.images import centred_camera
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map
from visloc.methods import configure
from visloc.store import MapStore

MAP_POSES = [
    look_pose((x, y, 0.0), yaw)
    for x, y, yaw in [
        (-0.4, 0.0, -6),
        (-0.2, 0.1, -3),
        (0.0, 0.0, 0),
        (0.2, -0.1, 3),
        (0.4, 0.0, 6),
    ]
]


@pytest.fixture(scope="module")
def wall_map(tmp_path_factory):
    root = write_rgbd_frames(tmp_path_factory.mktemp("wall") / "scene", MAP_POSES)
    with MapStore.open(str(root.parent / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("7scenes", root), store, ex, name="wall")
        return store.load_map()


def test_scans_hold_world_points_on_the_wall(wall_map):
    for image in wall_map.images:
        points = wall_map.features[image.id].points3d
        valid = np.isfinite(points).all(axis=1)
        assert valid.mean() > 0.9
        # Back-projected with the pose, every point lies on the wall z = 2.5 m.
        np.testing.assert_allclose(points[valid, 2], 2.5, atol=0.02)


@pytest.mark.parametrize("method", ["sift-3d", "asift-3d"])
def test_a_new_view_gets_its_metric_pose(wall_map, method):
    truth = look_pose((0.1, 0.05, 0.15), 1.5)
    rgb, _ = render_wall(wall_texture(), truth)
    localizer = configure(method, ["asift.max_tilt=1"]).create()
    localizer.prepare(wall_map)
    try:
        given = localizer.locate(rgb, centred_camera(RGBD_K[0, 0], 640, 480))
        unknown = localizer.locate(rgb)  # the matched scan's camera (the same sensor)
    finally:
        localizer.close()
    for result, source in ((given, "given"), (unknown, "map")):
        assert result.status == "localized", result.reason
        pose = result.camera_pose
        assert pose.estimator == "pnp" and pose.camera == source and pose.inliers >= 40
        estimate = np.array(pose.camera_to_world)
        assert np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) < 0.02
        assert rotation_angle_deg(estimate, truth) < 0.5
        (triangulated,) = result.alternatives
        assert triangulated.estimator == "triangulation"
        assert np.linalg.norm(np.array(triangulated.position) - truth[:3, 3]) < 0.05
        # The matched view is the nearest scan, and its stored pose is the map's, not ours.
        assert result.view.pose == MAP_POSES[2].tolist() or result.view.image.endswith(
            ("000001.color.png", "000003.color.png")
        )
        candidates = result.candidates
        assert candidates[0].inliers == pose.inliers and candidates[0].forward >= pose.inliers


def test_an_unrelated_image_gets_no_pose(wall_map):
    localizer = configure("sift-3d").create()
    localizer.prepare(wall_map)
    try:
        result = localizer.locate(textured_scene(77, (480, 640)))
    finally:
        localizer.close()
    assert result.status == "uncertain" and result.camera_pose is None
    assert "pose unknown" in result.reason


def test_a_map_without_depth_is_refused(tmp_path):
    from tests.synthetic import write_places

    write_places(tmp_path / "data", n_places=1, views=2)
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("folders", tmp_path / "data"), store, ex, name="flat")
        data = store.load_map()
    with pytest.raises(IncompatibleMapError, match="no 3-D points"):
        configure("asift-3d").create().prepare(data)


def test_a_shortlist_from_the_image_index_gives_the_same_pose(wall_map):
    truth = look_pose((0.1, 0.05, 0.15), 1.5)
    rgb, _ = render_wall(wall_texture(), truth)
    poses = {}
    for shortlist in (0, 2):
        localizer = configure("sift-3d", [f"retrieval.shortlist={shortlist}"]).create()
        localizer.prepare(wall_map)
        try:
            result = localizer.locate(rgb)
        finally:
            localizer.close()
        assert result.status == "localized"
        assert len(result.candidates) == (5 if shortlist == 0 else 2)
        poses[shortlist] = np.array(result.camera_pose.camera_to_world)
    np.testing.assert_allclose(poses[2][:3, 3], poses[0][:3, 3], atol=0.01)
