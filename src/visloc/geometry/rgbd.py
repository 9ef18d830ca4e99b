"""RGB-D geometry: depth look-up at keypoints and back-projection into camera/world points."""

from __future__ import annotations

import numpy as np


def sample_depth(
    depth: np.ndarray, pixels: np.ndarray, *, radius: int = 1, scale: float = 0.001
) -> np.ndarray:
    """Depth in metres at sub-pixel keypoints: the median of the valid depths in a
    (2r+1)x(2r+1) window around each (0 = invalid in Kinect depth). NaN where none is valid.

    The window absorbs the small misregistration between colour and depth images and the
    holes at depth edges, without mixing foreground and background the way a mean would.
    """
    height, width = depth.shape
    centre = np.rint(pixels).astype(np.int64)
    offsets = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(offsets, offsets, indexing="ij")
    xs = centre[:, 0:1] + dx.ravel()[None, :]
    ys = centre[:, 1:2] + dy.ravel()[None, :]
    inside = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
    values = np.zeros(xs.shape, dtype=np.float64)
    values[inside] = depth[ys[inside], xs[inside]]
    values[values <= 0] = np.nan
    # Windows without a valid depth stay NaN (skipped rather than warned about by nanmedian).
    found = np.isfinite(values).any(axis=1)
    metres = np.full(len(values), np.nan)
    metres[found] = np.nanmedian(values[found], axis=1) * scale
    return metres


def back_project(pixels: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame 3-D points (N, 3) of pixels (N, 2) at depths (N,), pinhole K."""
    x = (pixels[:, 0] - K[0, 2]) / K[0, 0]
    y = (pixels[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * depth_m, y * depth_m, depth_m], axis=1)


def to_world(points: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) in world coordinates."""
    return points @ camera_to_world[:3, :3].T + camera_to_world[:3, 3]


def bearings(pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit viewing rays (N, 3) in the camera frame through pixels (N, 2)."""
    rays = np.column_stack([pixels, np.ones(len(pixels))]) @ np.linalg.inv(K).T
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)
