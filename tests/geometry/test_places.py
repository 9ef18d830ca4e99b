import numpy as np
import pytest

from visloc.geometry.places import (
    assign_to_places,
    cluster_poses,
    rotation_angle_deg,
    trajectory_edges,
)


def _pose(x: float, y: float, yaw_deg: float = 0.0) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    pose = np.eye(4)
    pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]  # yaw about the y axis
    pose[:3, 3] = [x, y, 0]
    return pose


def test_clusters_are_numbered_in_visit_order():
    poses = np.stack([_pose(5, 0)] * 3 + [_pose(0, 0)] * 3 + [_pose(5, 0)] * 2)
    labels, centres = cluster_poses(poses, 2)
    assert labels.tolist() == [0, 0, 0, 1, 1, 1, 0, 0]
    assert np.allclose(centres[0][:3], [5, 0, 0]) and np.allclose(centres[1][:3], [0, 0, 0])


def test_heading_separates_views_from_one_spot():
    poses = np.stack([_pose(0, 0, 0)] * 4 + [_pose(0, 0, 180)] * 4)
    labels, centres = cluster_poses(poses, 2, heading_weight=1.0)
    assert labels.tolist() == [0] * 4 + [1] * 4
    assert assign_to_places(np.stack([_pose(0.1, 0, 170)]), centres, 1.0).tolist() == [1]


def test_trajectory_edges_count_transitions_once_per_pair():
    assert trajectory_edges(np.array([0, 0, 1, 1, 0, 2, 2])) == [(0, 1, 2), (0, 2, 1)]
    assert trajectory_edges(np.array([3, 3])) == []


def test_rotation_angle():
    assert rotation_angle_deg(_pose(0, 0, 0), _pose(1, 1, 90)) == np.float64(90.0)
    assert abs(rotation_angle_deg(_pose(0, 0, 10), _pose(0, 0, -20)) - 30.0) < 1e-9


def test_rotation_angle_ignores_a_slightly_scaled_recorded_rotation():
    from scipy.spatial.transform import Rotation

    from visloc.geometry.places import rotation_angle_deg
    from visloc.geometry.rgbd import viewing_angle_deg

    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec([0.2, -0.5, 0.1]).as_matrix()
    recorded = pose.copy()
    recorded[:3, :3] *= 0.99993  # like 7-Scenes' pose files (determinant ~0.9998)
    assert rotation_angle_deg(pose, recorded) < 1e-6  # the trace formula alone gave 0.7°
    turned = pose.copy()
    turned[:3, :3] = pose[:3, :3] @ Rotation.from_rotvec([0, np.radians(10), 0]).as_matrix()
    assert rotation_angle_deg(turned, recorded) == pytest.approx(10.0, abs=1e-6)
    assert viewing_angle_deg(pose, recorded[None])[0] < 1e-6


def test_top_view_looks_down_the_cameras_up():
    from tests.synthetic import look_pose
    from visloc.geometry.places import top_view_basis

    # Upright cameras (image y along world +y, so "up" is -y) walking mostly along x.
    poses = np.stack([look_pose((x, 0.1 * x, 0.3 * np.sin(x)), 10 * x) for x in range(6)])
    origin, axes = top_view_basis(poses[:, :3, 3], poses[:, :3, :3])
    np.testing.assert_allclose(axes @ axes.T, np.eye(2), atol=1e-9)
    np.testing.assert_allclose(np.cross(axes[0], axes[1]), [0, -1, 0], atol=1e-9)
    assert abs(axes[0] @ [1, 0, 0]) > 0.9  # the main direction of the walk
    np.testing.assert_allclose(origin, poses[:, :3, 3].mean(axis=0))
    # Without rotations: the plane of the two main directions.
    _, pca = top_view_basis(poses[:, :3, 3])
    assert abs(pca[0] @ [1, 0, 0]) > 0.9
