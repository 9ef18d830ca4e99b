"""Estimate a camera's focal length from posed RGB-D frames of the map itself.

For frame pairs (a, b) with known poses, keypoints matched between them are back-projected
from a's depth and projected into b; with the right colour focal length f, the projections
land on b's keypoints. a's depth is read where each keypoint's colour ray (through f) meets
the depth image (the depth camera keeps its own K). The estimate is the f minimising the
median reprojection error over all pairs (a bounded 1-D search): robust to wrong matches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visloc.geometry.rgbd import back_project, colour_to_depth_pixels, sample_depth, to_world


@dataclass(frozen=True)
class PairObservations:
    """Matched keypoints of frames a and b, both poses, and a's depth: either at its
    keypoints (``depth_a``, metres) or as its depth image with the depth camera's K, looked
    up where each keypoint's colour ray meets it for the focal length being tried."""

    pixels_a: np.ndarray  # (N, 2)
    depth_a: np.ndarray | None  # (N,) metres
    pixels_b: np.ndarray  # (N, 2)
    pose_a: np.ndarray  # camera-to-world
    pose_b: np.ndarray
    depth_image_a: np.ndarray | None = None
    depth_intrinsics: np.ndarray | None = None

    def depth_at(self, K: np.ndarray) -> np.ndarray:
        """a's depth (metres, NaN where invalid) at its keypoints for colour camera K."""
        if self.depth_image_a is None or self.depth_intrinsics is None:
            if self.depth_a is None:
                raise ValueError("a pair needs depth_a or a depth image and its K")
            return self.depth_a
        return sample_depth(
            self.depth_image_a, colour_to_depth_pixels(self.pixels_a, K, self.depth_intrinsics)
        )


#: How far a query's aspect ratio may differ from the map camera's (a share) for the map's
#: intrinsics, scaled to the query's size, to stand for the query's camera: a resize keeps
#: the aspect to rounding, a crop or another camera does not.
ASPECT_TOLERANCE = 0.01


def scaled_intrinsics(
    K: np.ndarray, size: tuple[int, int], to_size: tuple[int, int]
) -> np.ndarray | None:
    """K of an image of ``size`` (width, height) for the same camera's image resized to
    ``to_size``; None where the aspect ratios differ by more than :data:`ASPECT_TOLERANCE`
    (a crop, a panorama or another camera: nothing says what its intrinsics are)."""
    (width, height), (to_width, to_height) = size, to_size
    if min(width, height, to_width, to_height) <= 0:
        return None
    sx, sy = to_width / width, to_height / height
    if abs(sx - sy) > ASPECT_TOLERANCE * max(sx, sy):
        return None
    return np.diag([sx, sy, 1.0]) @ np.asarray(K, np.float64)


def intrinsics_with_focal(K: np.ndarray, focal: float) -> np.ndarray:
    """K with fx = fy = focal, principal point kept."""
    out = K.astype(np.float64).copy()
    out[0, 0] = out[1, 1] = focal
    return out


def reprojection_errors(pairs: list[PairObservations], K: np.ndarray) -> np.ndarray:
    """Pixel distances between b's keypoints and a's keypoints carried over through depth."""
    errors = []
    for p in pairs:
        world = to_world(back_project(p.pixels_a, p.depth_at(K), K), p.pose_a)
        camera = to_world(world, np.linalg.inv(p.pose_b))
        in_front = camera[:, 2] > 0.1  # False for NaN depth too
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

    from scipy.optimize import minimize_scalar  # half a second to import: only here

    fit = minimize_scalar(cost, bounds=bounds, method="bounded", options={"xatol": 0.1})
    return float(fit.x), float(fit.fun)
