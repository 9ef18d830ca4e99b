"""Estimate a camera's focal length from posed RGB-D frames of the map itself.

For frame pairs (a, b) with known poses, keypoints matched between them are back-projected
from a's depth and projected into b; with the right focal length f (used for both, as one
pinhole camera), the projections land on b's keypoints. The estimate is the f minimising the
median reprojection error over all pairs (a bounded 1-D search): robust to wrong matches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from visloc.geometry.rgbd import back_project, to_world


@dataclass(frozen=True)
class PairObservations:
    """Matched keypoints of frames a and b, a's depth at its keypoints, both poses."""

    pixels_a: np.ndarray  # (N, 2)
    depth_a: np.ndarray  # (N,) metres
    pixels_b: np.ndarray  # (N, 2)
    pose_a: np.ndarray  # camera-to-world
    pose_b: np.ndarray


def intrinsics_with_focal(K: np.ndarray, focal: float) -> np.ndarray:
    """K with fx = fy = focal, principal point kept."""
    out = K.astype(np.float64).copy()
    out[0, 0] = out[1, 1] = focal
    return out


def reprojection_errors(pairs: list[PairObservations], K: np.ndarray) -> np.ndarray:
    """Pixel distances between b's keypoints and a's keypoints carried over through depth."""
    errors = []
    for p in pairs:
        world = to_world(back_project(p.pixels_a, p.depth_a, K), p.pose_a)
        camera = to_world(world, np.linalg.inv(p.pose_b))
        in_front = camera[:, 2] > 0.1
        projected = camera[in_front] @ K.T
        projected = projected[:, :2] / projected[:, 2:]
        errors.append(np.linalg.norm(projected - p.pixels_b[in_front], axis=1))
    return np.concatenate(errors) if errors else np.zeros(0)


def estimate_focal(
    pairs: list[PairObservations], K: np.ndarray, bounds: tuple[float, float] = (400.0, 800.0)
) -> tuple[float, float]:
    """(focal length, median reprojection error in pixels at that focal length)."""

    def cost(focal: float) -> float:
        return float(np.median(reprojection_errors(pairs, intrinsics_with_focal(K, focal))))

    fit = minimize_scalar(cost, bounds=bounds, method="bounded", options={"xatol": 0.1})
    return float(fit.x), float(fit.fun)
