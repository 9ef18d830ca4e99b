import numpy as np

from visloc.geometry.calibration import (
    PairObservations,
    estimate_focal,
    intrinsics_with_focal,
    reprojection_errors,
    scaled_intrinsics,
)
from visloc.geometry.rgbd import back_project, to_world

K585 = np.array([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]])


def _pair(true_focal: float, seed: int) -> PairObservations:
    rng = np.random.default_rng(seed)
    K = intrinsics_with_focal(K585, true_focal)
    pose_a = np.eye(4)
    pose_b = np.eye(4)
    angle = np.radians(8)
    pose_b[:3, :3] = [
        [np.cos(angle), 0, np.sin(angle)],
        [0, 1, 0],
        [-np.sin(angle), 0, np.cos(angle)],
    ]
    pose_b[:3, 3] = [0.3, 0.05, 0.1]
    pixels_a = np.column_stack([rng.uniform(60, 580, 300), rng.uniform(60, 420, 300)])
    depth = rng.uniform(1.0, 3.0, 300)
    world = to_world(back_project(pixels_a, depth, K), pose_a)
    camera_b = to_world(world, np.linalg.inv(pose_b))
    projected = camera_b @ K.T
    pixels_b = projected[:, :2] / projected[:, 2:]
    pixels_b[:30] += rng.uniform(-80, 80, (30, 2))  # wrong matches
    return PairObservations(pixels_a, depth, pixels_b, pose_a, pose_b)


def test_focal_length_is_recovered_from_posed_pairs():
    pairs = [_pair(525.0, s) for s in range(3)]
    focal, median_error = estimate_focal(pairs, K585)
    assert abs(focal - 525.0) < 0.5
    assert median_error < 0.1
    wrong = np.median(reprojection_errors(pairs, K585))
    assert wrong > 2.0  # the depth camera's 585 does not fit these views


def _pair_on_a_wall(colour_focal: float, seed: int) -> PairObservations:
    """A tilted wall seen by a depth camera with f = 585 and a colour camera with its own f."""
    rng = np.random.default_rng(seed)
    colour_K = intrinsics_with_focal(K585, colour_focal)

    def on_wall(rays: np.ndarray) -> np.ndarray:  # the plane z = 2 + 0.3 x
        return rays * (2.0 / (rays[:, 2] - 0.3 * rays[:, 0]))[:, None]

    ys, xs = np.mgrid[0:480, 0:640]
    depth_rays = np.column_stack([xs.ravel(), ys.ravel(), np.ones(xs.size)]) @ np.linalg.inv(K585).T
    depth_image = np.rint(on_wall(depth_rays)[:, 2] * 1000).reshape(480, 640).astype(np.uint16)
    pixels_a = np.column_stack([rng.uniform(40, 600, 300), rng.uniform(40, 440, 300)])
    colour_rays = np.column_stack([pixels_a, np.ones(300)]) @ np.linalg.inv(colour_K).T
    pose_b = np.eye(4)
    pose_b[:3, 3] = [0.4, 0.05, 0.1]
    camera_b = to_world(on_wall(colour_rays), np.linalg.inv(pose_b))
    projected = camera_b @ colour_K.T
    return PairObservations(
        pixels_a,
        None,
        projected[:, :2] / projected[:, 2:],
        np.eye(4),
        pose_b,
        depth_image_a=depth_image,
        depth_intrinsics=K585,
    )


def test_colour_focal_is_recovered_when_depth_has_its_own_camera():
    pairs = [_pair_on_a_wall(525.0, s) for s in range(2)]
    focal, median_error = estimate_focal(pairs, K585)
    assert abs(focal - 525.0) < 1.0
    assert median_error < 0.5


def test_intrinsics_follow_a_resize_and_refuse_another_aspect():
    K = np.array([[518.2, 0, 320.0], [0, 519.0, 240.0], [0, 0, 1.0]])
    half = scaled_intrinsics(K, (640, 480), (320, 240))
    assert np.allclose(half, [[259.1, 0, 160.0], [0, 259.5, 120.0], [0, 0, 1.0]])
    assert np.array_equal(scaled_intrinsics(K, (640, 480), (640, 480)), K)
    assert scaled_intrinsics(K, (640, 480), (321, 240)) is not None  # rounding of a resize
    for other in ((640, 360), (12000, 3000), (480, 640), (0, 0)):
        assert scaled_intrinsics(K, (640, 480), other) is None
