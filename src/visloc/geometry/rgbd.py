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


def project(
    points: np.ndarray, camera_to_world: np.ndarray, K: np.ndarray, *, min_depth_m: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) of world points (N, 3) in a pinhole camera (``camera_to_world`` 4x4, K),
    and which lie in front of it (at least ``min_depth_m``); behind it the pixels are NaN."""
    pixels, z = project_with_depth(points, camera_to_world, K, min_depth_m=min_depth_m)
    return pixels, z >= min_depth_m


def project_with_depth(
    points: np.ndarray, camera_to_world: np.ndarray, K: np.ndarray, *, min_depth_m: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project`'s pixels, and each point's depth along the optical axis (metres)."""
    local = (points - camera_to_world[:3, 3]) @ camera_to_world[:3, :3]
    z = local[:, 2]
    in_front = z >= min_depth_m
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(in_front, K[0, 0] * local[:, 0] / z + K[0, 2], np.nan)
        v = np.where(in_front, K[1, 1] * local[:, 1] / z + K[1, 2], np.nan)
    return np.column_stack([u, v]), z


def bearings(pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit viewing rays (N, 3) in the camera frame through pixels (N, 2)."""
    rays = np.column_stack([pixels, np.ones(len(pixels))]) @ np.linalg.inv(K).T
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def depth_points(
    depth: np.ndarray, K: np.ndarray, *, step: int = 8, scale: float = 0.001
) -> np.ndarray:
    """Camera-frame 3-D points (P, 3) of the valid depth pixels on a grid of every
    ``step``-th pixel (0 = invalid in Kinect depth)."""
    ys, xs = np.mgrid[0 : depth.shape[0] : step, 0 : depth.shape[1] : step]
    metres = depth[ys, xs].astype(np.float64).ravel() * scale
    valid = metres > 0
    pixels = np.column_stack([xs.ravel()[valid], ys.ravel()[valid]]).astype(np.float64)
    return back_project(pixels, metres[valid], K)


def visible_shares(
    points: np.ndarray,
    camera_to_world: np.ndarray,
    depths: np.ndarray,
    K: np.ndarray,
    *,
    tolerance_m: float = 0.1,
    scale: float = 0.001,
) -> np.ndarray:
    """Share of world points (P, 3) that each of S depth cameras sees: in front of it, inside
    its image, and within ``tolerance_m`` of the depth it measured there — a point hidden
    behind a nearer surface, or where the camera has no depth, does not count.

    ``camera_to_world`` is (S, 4, 4) and ``depths`` (S, H, W) raw depth images.
    """
    if len(points) == 0:
        return np.zeros(len(camera_to_world))
    rotations, centres = camera_to_world[:, :3, :3], camera_to_world[:, :3, 3]
    # Camera coordinates R^T (p - c) of every point in every camera: (S, P, 3).
    local = np.einsum("sji,spj->spi", rotations, points[None, :, :] - centres[:, None, :])
    z = local[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(K[0, 0] * local[..., 0] / z + K[0, 2])
        v = np.rint(K[1, 1] * local[..., 1] / z + K[1, 2])
    height, width = depths.shape[1:]
    inside = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    scan, which = np.nonzero(inside)
    measured = depths[scan, v[inside].astype(np.int64), u[inside].astype(np.int64)] * scale
    agrees = (measured > 0) & (np.abs(measured - z[inside]) <= tolerance_m)
    seen = np.zeros(z.shape, dtype=bool)
    seen[scan[agrees], which[agrees]] = True
    return seen.mean(axis=1)


def viewing_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between the optical axes (camera z) of camera-to-world poses: a is
    (4, 4) or (N, 4, 4), b is (M, 4, 4); the result broadcasts to (N, M) or (M,)."""
    # Unit axes: recorded rotations are not always exactly orthonormal, and a dot product of
    # 0.9999 would already read as 0.8°.
    axes_a = np.asarray(a)[..., :3, 2]
    axes_b = np.asarray(b)[..., :3, 2]
    axes_a = axes_a / np.linalg.norm(axes_a, axis=-1, keepdims=True)
    axes_b = axes_b / np.linalg.norm(axes_b, axis=-1, keepdims=True)
    cos = axes_a @ axes_b.T if axes_a.ndim == 2 else axes_b @ axes_a
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def colour_to_depth_pixels(
    pixels: np.ndarray, colour_K: np.ndarray, depth_K: np.ndarray
) -> np.ndarray:
    """Where the rays through colour pixels (N, 2) meet the depth image, for a depth camera
    at the colour camera's centre and orientation: the homography ``depth_K · colour_K⁻¹``.

    Reading depth at a colour keypoint's own coordinates is only right when both cameras share
    K: with 7-Scenes' depth f = 585 and a colour f near 520, a pixel 300 px from the centre
    would read the depth 37 px away. The few centimetres between the two Kinect lenses are
    not modelled (no parallax term).
    """
    homogeneous = (
        np.column_stack([pixels, np.ones(len(pixels))]) @ (depth_K @ np.linalg.inv(colour_K)).T
    )
    return homogeneous[:, :2] / homogeneous[:, 2:]
