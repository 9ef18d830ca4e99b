import numpy as np
from scipy.spatial.transform import Rotation

from visloc.geometry.posegraph import Constraint, optimise_pose_graph, trajectory_errors
from visloc.geometry.rgbd import to_world
from visloc.mapping.register import RegistrationOptions, register_scans
from visloc.types import Features


def _pose(rotvec, centre) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    pose[:3, 3] = centre
    return pose


def _trajectory(n: int) -> np.ndarray:
    """Cameras on a circle of radius 1 m, looking outwards, ending where they began."""
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([_pose([0, a, 0], [np.sin(a), 0, np.cos(a)]) for a in angles])


def test_trajectory_errors_are_zero_for_the_truth_in_another_frame():
    truth = _trajectory(8)
    moved = _pose([0.3, 0.1, 0], [5, 1, 2]) @ truth
    errors = trajectory_errors(moved, truth)
    assert errors["ate_rmse_m"] < 1e-9 and errors["rpe_translation_mean_m"] < 1e-9


def test_pose_graph_spreads_a_loop_closure_over_the_drift():
    truth = _trajectory(12)
    relative = [np.linalg.inv(truth[k]) @ truth[k + 1] for k in range(11)]
    drift = _pose([0, 0.02, 0], [0.01, 0, 0])  # each odometry step slightly wrong
    initial = [truth[0]]
    for step in relative:
        initial.append(initial[-1] @ step @ drift)
    constraints = [Constraint(k, k + 1, relative[k] @ drift) for k in range(11)]
    constraints.append(Constraint(0, 11, np.linalg.inv(truth[0]) @ truth[11], loop=True))
    optimised = optimise_pose_graph(initial, constraints)
    before = trajectory_errors(np.stack(initial), truth)["ate_rmse_m"]
    after = trajectory_errors(np.stack(optimised), truth)["ate_rmse_m"]
    assert after < before / 3


def test_register_scans_recovers_known_poses():
    rng = np.random.default_rng(0)
    world = rng.uniform(-3, 3, (400, 3))
    world[:, 1] = rng.uniform(-1, 1, 400)
    signatures = rng.integers(0, 256, (400, 128)).astype(np.uint8)
    truth = _trajectory(8)
    scans = []
    for pose in truth:
        camera = to_world(world, np.linalg.inv(pose))
        seen = np.flatnonzero(camera[:, 2] > 0.3)  # points in front of the camera
        noisy = np.clip(
            signatures[seen].astype(int) + rng.integers(-3, 4, (len(seen), 128)), 0, 255
        ).astype(np.uint8)
        scans.append(
            Features(
                np.zeros((len(seen), 4), np.float32),
                noisy,
                points3d=camera[seen].astype(np.float32),
            )
        )
    registration = register_scans(scans, RegistrationOptions(loop_gap=3, loop_min_inliers=30))
    estimated = np.stack(registration.poses)
    expected = np.linalg.inv(truth[0]) @ truth  # the first scan's frame is the world
    assert registration.failed_links == []
    assert any(c.loop for c in registration.constraints)
    assert np.allclose(estimated, expected, atol=1e-3)
