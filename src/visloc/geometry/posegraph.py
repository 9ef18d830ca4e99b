"""Pose-graph optimisation (GraphSLAM) with gtsam, and trajectory errors against the truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visloc.geometry.places import rotation_angle_deg
from visloc.geometry.rigid import kabsch


@dataclass(frozen=True)
class Constraint:
    """A measured relative pose: ``poses[i]^-1 @ poses[j] ≈ relative``."""

    i: int
    j: int
    relative: np.ndarray  # 4x4
    loop: bool = False


def optimise_pose_graph(
    initial: list[np.ndarray],
    constraints: list[Constraint],
    *,
    rotation_sigma: float = 0.02,
    translation_sigma: float = 0.02,
    loop_huber: float = 1.0,
) -> list[np.ndarray]:
    """Camera-to-world poses that best agree with all constraints (Levenberg-Marquardt).

    The first pose is held fixed; loop closures get a Huber loss, so one wrong closure cannot
    bend the whole trajectory.
    """
    import gtsam

    graph = gtsam.NonlinearFactorGraph()
    sigmas = np.array([rotation_sigma] * 3 + [translation_sigma] * 3)
    odometry = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    loops = gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.Huber.Create(loop_huber), odometry
    )
    graph.add(
        gtsam.PriorFactorPose3(
            0, gtsam.Pose3(initial[0]), gtsam.noiseModel.Diagonal.Sigmas(sigmas * 1e-3)
        )
    )
    for c in constraints:
        graph.add(
            gtsam.BetweenFactorPose3(
                c.i, c.j, gtsam.Pose3(c.relative), loops if c.loop else odometry
            )
        )
    values = gtsam.Values()
    for k, pose in enumerate(initial):
        values.insert(k, gtsam.Pose3(pose))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    return [result.atPose3(k).matrix() for k in range(len(initial))]


def align_trajectory(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Estimated camera-to-world poses (N, 4, 4) moved rigidly onto the truth's frame
    (Kabsch on the camera centres), as absolute trajectory error is defined."""
    rotation, translation = kabsch(estimated[:, :3, 3], truth[:, :3, 3])
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rotation, translation
    return transform @ estimated


def trajectory_errors(estimated: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Absolute trajectory error (after alignment) and consecutive relative pose error."""
    aligned = align_trajectory(estimated, truth)
    ate = np.linalg.norm(aligned[:, :3, 3] - truth[:, :3, 3], axis=1)
    relative_est = np.linalg.inv(estimated[:-1]) @ estimated[1:]
    relative_true = np.linalg.inv(truth[:-1]) @ truth[1:]
    rpe_t = np.linalg.norm(relative_est[:, :3, 3] - relative_true[:, :3, 3], axis=1)
    rpe_r = rotation_angle_deg(relative_est, relative_true)
    return {
        "ate_rmse_m": float(np.sqrt(np.mean(ate**2))),
        "ate_mean_m": float(ate.mean()),
        "ate_median_m": float(np.median(ate)),
        "rpe_translation_mean_m": float(rpe_t.mean()) if len(rpe_t) else 0.0,
        "rpe_rotation_mean_deg": float(np.mean(rpe_r)) if len(rpe_t) else 0.0,
    }
