import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visloc.geometry.pose import (
    estimate_pose_pnp,
    estimate_pose_unknown_focal,
    refine_pose,
    triangulate_centre,
)
from visloc.geometry.rgbd import back_project, bearings, project, sample_depth, to_world
from visloc.geometry.rigid import kabsch, ransac_rigid

K = np.array([[525.0, 0, 320], [0, 525.0, 240], [0, 0, 1]])


def _pose(rotvec, centre) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    pose[:3, 3] = centre
    return pose


def _scene(n: int, pose: np.ndarray, seed: int = 0):
    """World points seen by a camera (camera-to-world pose), and their pixels."""
    rng = np.random.default_rng(seed)
    pixels = np.column_stack([rng.uniform(20, 620, n), rng.uniform(20, 460, n)])
    depth = rng.uniform(1.0, 4.0, n)
    world = to_world(back_project(pixels, depth, K), pose)
    return world, pixels


def test_back_projection_round_trip():
    pixels = np.array([[320.0, 240.0], [845.0, 240.0]])
    points = back_project(pixels, np.array([2.0, 1.0]), K)
    assert points.tolist() == [[0.0, 0.0, 2.0], [1.0, 0.0, 1.0]]
    projected = points @ K.T
    assert np.allclose(projected[:, :2] / projected[:, 2:], pixels)
    assert np.allclose(np.linalg.norm(bearings(pixels, K), axis=1), 1.0)


def test_depth_sampling_takes_the_valid_median():
    depth = np.zeros((5, 5), np.uint16)
    depth[1:4, 1:4] = [[1000, 1000, 0], [1200, 3000, 1100], [0, 1000, 1000]]
    values = sample_depth(depth, np.array([[2.2, 1.8], [0.0, 4.0], [10.0, 10.0]]))
    assert values[0] == pytest.approx(1.0)  # median of 1000,1000,1200,3000,1100,1000,1000
    assert np.isnan(values[1]) and np.isnan(values[2])  # only zeros / outside the image


def test_kabsch_recovers_a_rigid_transform_and_batches():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(20, 3))
    truth = _pose([0.3, -0.2, 0.9], [1.0, 2.0, -0.5])
    target = to_world(source, truth)
    rotation, translation = kabsch(source, target)
    assert np.allclose(rotation, truth[:3, :3]) and np.allclose(translation, truth[:3, 3])
    batch_r, batch_t = kabsch(np.stack([source, source]), np.stack([target, source]))
    assert np.allclose(batch_r[0], truth[:3, :3]) and np.allclose(batch_r[1], np.eye(3))
    assert np.allclose(batch_t[1], 0)


def test_ransac_rigid_ignores_outliers():
    rng = np.random.default_rng(1)
    source = rng.uniform(-2, 2, (100, 3))
    truth = _pose([0.0, 0.4, 0.1], [0.2, -0.1, 0.3])
    target = to_world(source, truth) + rng.normal(0, 0.005, (100, 3))
    target[:30] = rng.uniform(-2, 2, (30, 3))  # 30 % wrong matches
    fit = ransac_rigid(source, target, threshold=0.03)
    assert fit is not None
    assert fit.inliers[30:].all() and not fit.inliers[:30].any()
    assert np.allclose(fit.matrix(), truth, atol=0.01)
    assert ransac_rigid(source[:2], target[:2]) is None


def test_pnp_recovers_the_pose_with_outliers():
    truth = _pose([0.1, -0.4, 0.05], [0.5, 0.2, -1.0])
    world, pixels = _scene(200, truth)
    rng = np.random.default_rng(2)
    noisy = pixels + rng.normal(0, 0.5, pixels.shape)
    noisy[:40] = rng.uniform(0, 640, (40, 2))  # 20 % wrong matches
    estimate = estimate_pose_pnp(world, noisy, K)
    assert estimate is not None
    assert np.linalg.norm(estimate.centre - truth[:3, 3]) < 0.02
    angle = Rotation.from_matrix(estimate.camera_to_world[:3, :3].T @ truth[:3, :3]).magnitude()
    assert np.degrees(angle) < 0.3
    assert estimate.inliers[40:].mean() > 0.95 and estimate.inliers[:40].mean() < 0.1
    assert estimate_pose_pnp(world[:8], pixels[:8], K) is None  # too few: pose unknown


def test_projection_is_back_projection_undone_and_nan_behind_the_camera():
    pose = _pose([0.2, 0.1, -0.3], [1.0, -0.5, 0.3])
    world, pixels = _scene(50, pose)
    projected, in_front = project(world, pose, K)
    assert in_front.all() and np.allclose(projected, pixels)
    behind = to_world(np.array([[0.0, 0.0, -1.0]]), pose)
    projected, in_front = project(behind, pose, K)
    assert not in_front[0] and np.isnan(projected).all()


def test_a_predicted_pose_is_refined_without_ransac_and_outliers_fall_out():
    truth = _pose([0.1, -0.4, 0.05], [0.5, 0.2, -1.0])
    world, pixels = _scene(200, truth, seed=4)
    rng = np.random.default_rng(5)
    noisy = pixels + rng.normal(0, 0.5, pixels.shape)
    noisy[:30] += rng.uniform(20, 60, (30, 2))  # 15 % wrong matches, off by 20-60 px
    # The prediction: 5 cm and 2 degrees off, as the previous frame's pose would be.
    predicted = truth @ _pose([0.0, np.radians(2.0), 0.0], [0.05, 0.0, 0.0])
    refined = refine_pose(world, noisy, K, predicted, reprojection_px=4.0)
    assert np.linalg.norm(refined.centre - truth[:3, 3]) < 0.005
    angle = Rotation.from_matrix(refined.camera_to_world[:3, :3].T @ truth[:3, :3]).magnitude()
    assert np.degrees(angle) < 0.1
    assert not refined.inliers[:30].any() and refined.inliers[30:].mean() > 0.95


def test_triangulation_from_angular_relations():
    truth = _pose([0.2, 0.3, -0.1], [1.0, -0.5, 0.8])
    world, pixels = _scene(60, truth, seed=3)
    estimate = triangulate_centre(world, pixels, K, initial=truth[:3, 3] + [0.4, -0.3, 0.3])
    assert np.allclose(estimate.centre, truth[:3, 3], atol=1e-6)
    assert np.allclose(estimate.camera_to_world[:3, :3], truth[:3, :3], atol=1e-6)
    assert estimate.inliers.all()
    # Robust to wrong matches: 15 % of pixels replaced.
    rng = np.random.default_rng(4)
    bad = pixels.copy()
    bad[:9] = rng.uniform(0, 640, (9, 2))
    robust = triangulate_centre(world, bad, K, initial=truth[:3, 3] + [0.3, 0.3, 0.0])
    assert np.linalg.norm(robust.centre - truth[:3, 3]) < 0.02
    assert not robust.inliers[:9].all() and robust.inliers[9:].mean() > 0.9


def test_unknown_focal_length_is_found_with_the_pose():
    truth = _pose([0.05, 0.3, -0.1], [0.2, -0.1, 0.4])
    world, pixels = _scene(200, truth, seed=4)  # seen with f = 525, centre (320, 240)
    rng = np.random.default_rng(5)
    noisy = pixels + rng.normal(0, 0.5, pixels.shape)
    noisy[:30] = rng.uniform(0, 640, (30, 2))
    found = estimate_pose_unknown_focal(world, noisy, (640, 480), initial_focal=768.0)
    assert found is not None
    estimate, focal = found
    assert abs(focal - 525.0) < 3.0
    assert np.linalg.norm(estimate.centre - truth[:3, 3]) < 0.02
    angle = Rotation.from_matrix(estimate.camera_to_world[:3, :3].T @ truth[:3, :3]).magnitude()
    assert np.degrees(angle) < 0.3
    assert estimate.inliers[30:].mean() > 0.95 and estimate.inliers[:30].mean() < 0.1
    assert estimate_pose_unknown_focal(world[:8], pixels[:8], (640, 480), initial_focal=768) is None


def test_similarity_recovers_scale_rotation_and_translation():
    from scipy.spatial.transform import Rotation

    from visloc.geometry.rigid import similarity

    rng = np.random.default_rng(4)
    source = rng.normal(size=(20, 3))
    rotation = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    target = 2.5 * source @ rotation.T + [1.0, -2.0, 0.5]
    scale, found, translation = similarity(source, target)
    assert abs(scale - 2.5) < 1e-9
    np.testing.assert_allclose(found, rotation, atol=1e-9)
    np.testing.assert_allclose(translation, [1.0, -2.0, 0.5], atol=1e-9)
