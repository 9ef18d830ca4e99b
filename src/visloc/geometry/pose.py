"""Camera pose from 2-D/3-D matches: PnP with RANSAC and refinement, and the paper's
triangulation from angular relations (Hsiang et al.).

Triangulation: for matched 3-D points m_i, m_j and the angle θ_ij between their viewing rays
(from the pixels and K), the optical centre C satisfies
``(m_i - C)·(m_j - C) = |m_i - C| |m_j - C| cos θ_ij``. Divided by the two lengths it becomes
``cos∠(m_i - C, m_j - C) - cos θ_ij = 0``, solved for C by robust non-linear least squares
(scipy, soft-L1 loss) over many pairs; the orientation then aligns the camera-frame rays with
the world directions C -> m_i (Kabsch on unit vectors).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from visloc.geometry.rgbd import bearings, project
from visloc.geometry.rigid import best_rotation


@dataclass(frozen=True)
class PoseEstimate:
    """A camera-to-world pose and the matches it explains."""

    camera_to_world: np.ndarray  # (4, 4)
    inliers: np.ndarray  # bool (N,)

    @property
    def centre(self) -> np.ndarray:
        """The optical centre in world coordinates."""
        return self.camera_to_world[:3, 3]


def _robust_orientation(
    rays: np.ndarray, directions: np.ndarray, tolerance: float, rounds: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation aligning rays with directions, refitted on the rays within the median error
    (or ``tolerance``, whichever is larger) until the set settles; then the final inliers."""
    keep = np.ones(len(rays), dtype=bool)
    for _ in range(rounds):
        rotation = best_rotation(rays[keep], directions[keep])
        error = np.arccos(np.clip(np.einsum("ij,ij->i", rays @ rotation.T, directions), -1, 1))
        updated = error <= max(tolerance, float(np.median(error)))
        if np.array_equal(updated, keep) or updated.sum() < 3:
            break
        keep = updated
    inliers = error <= tolerance
    if inliers.sum() >= 3:
        rotation = best_rotation(rays[inliers], directions[inliers])
    return rotation, inliers


def _camera_to_world(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    rotation, _ = cv2.Rodrigues(rvec)
    pose = np.eye(4)
    pose[:3, :3] = rotation.T
    pose[:3, 3] = (-rotation.T @ tvec).ravel()
    return pose


def _errors(
    world: np.ndarray, image: np.ndarray, K: np.ndarray, rvec: np.ndarray, tvec: np.ndarray
) -> np.ndarray:
    """Reprojection errors (pixels) of 2D-3D matches under a world-to-camera pose
    (Rodrigues), infinite behind the camera."""
    projected, in_front = project(world, _camera_to_world(rvec, tvec), K)
    error = np.linalg.norm(projected - image, axis=1)
    return np.where(in_front, error, np.inf)


def refine_pose(
    points3d: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    initial: np.ndarray,
    *,
    reprojection_px: float = 4.0,
    rounds: int = 4,
) -> PoseEstimate:
    """A camera-to-world pose refined from ``initial`` on 2D-3D matches without RANSAC, as
    ORB-SLAM's tracking optimises the pose of a frame matched by projection: ``rounds`` of
    Levenberg-Marquardt, each on the better half of the matches under the current pose (their
    median error, or ``reprojection_px`` where that is larger: a least-squares fit on every
    match is pulled by the wrong ones, which ORB-SLAM's Huber kernel holds back), then one on
    the matches within ``reprojection_px``; the matches the final pose explains."""
    world = np.ascontiguousarray(points3d, np.float64)
    image = np.ascontiguousarray(pixels, np.float64)
    world_to_camera = np.linalg.inv(initial)
    rvec, _ = cv2.Rodrigues(world_to_camera[:3, :3])
    tvec = world_to_camera[:3, 3:].copy()
    error = _errors(world, image, K, rvec, tvec)
    for round_ in range(rounds + 1):
        finite = error[np.isfinite(error)]
        if len(finite) < 4:
            break
        last = round_ == rounds
        gate = reprojection_px if last else max(reprojection_px, float(np.median(finite)))
        keep = error <= gate
        if keep.sum() < 4:
            break
        rvec, tvec = cv2.solvePnPRefineLM(world[keep], image[keep], K, None, rvec, tvec)
        error = _errors(world, image, K, rvec, tvec)
    return PoseEstimate(_camera_to_world(rvec, tvec), error <= reprojection_px)


def estimate_pose_pnp(
    points3d: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    *,
    reprojection_px: float = 4.0,
    iterations: int = 1000,
    confidence: float = 0.999,
    min_inliers: int = 12,
) -> PoseEstimate | None:
    """PnP + RANSAC (OpenCV, EPnP on minimal samples) then Levenberg-Marquardt on the inliers.

    None when fewer than ``min_inliers`` matches agree: the pose is then unknown.
    """
    if len(points3d) < max(min_inliers, 4):
        return None
    objects = np.ascontiguousarray(points3d, dtype=np.float64)
    images = np.ascontiguousarray(pixels, dtype=np.float64)
    try:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            objects,
            images,
            K,
            None,
            iterationsCount=iterations,
            reprojectionError=reprojection_px,
            confidence=confidence,
            flags=cv2.SOLVEPNP_EPNP,
        )
    except cv2.error:  # degenerate input (e.g. all points on a line): no pose
        return None
    if not ok or inliers is None or len(inliers) < min_inliers:
        return None
    chosen = inliers.ravel().astype(np.intp)
    rvec, tvec = cv2.solvePnPRefineLM(objects[chosen], images[chosen], K, None, rvec, tvec)
    pose = _camera_to_world(rvec, tvec)
    if not np.isfinite(pose).all():  # a degenerate sample (e.g. all points on a line)
        return None
    mask = np.zeros(len(points3d), dtype=bool)
    mask[chosen] = True
    return PoseEstimate(pose, mask)


def estimate_pose_colmap(
    points3d: np.ndarray,
    pixels: np.ndarray,
    image_size: tuple[int, int],
    *,
    K: np.ndarray | None = None,
    initial_focal: float | None = None,
    reprojection_px: float = 4.0,
    min_inliers: int = 12,
    seed: int = 0,
) -> tuple[PoseEstimate, np.ndarray] | None:
    """Camera pose from 2D-3D matches with pycolmap's LO-RANSAC and non-linear refinement:
    with a known ``K`` (P3P samples), or an uncalibrated camera (``K`` None: principal point
    at the image centre, square pixels, the focal length estimated with the pose from
    ``initial_focal``, P4Pf samples). ``image_size`` is (width, height). Returns the pose and
    the K it used, or None when fewer than ``min_inliers`` matches agree.
    """
    import pycolmap

    if len(points3d) < max(min_inliers, 4):
        return None
    width, height = image_size
    estimation = pycolmap.AbsolutePoseEstimationOptions()
    estimation.ransac.max_error = float(reprojection_px)
    estimation.ransac.random_seed = seed
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    if K is None:
        if initial_focal is None:
            raise ValueError("an uncalibrated camera needs an initial focal length")
        camera = pycolmap.Camera(
            model="SIMPLE_PINHOLE",
            width=int(width),
            height=int(height),
            params=[float(initial_focal), width / 2.0, height / 2.0],
        )
        estimation.estimate_focal_length = True
        refinement.refine_focal_length = True
    else:
        camera = pycolmap.Camera(
            model="PINHOLE",
            width=int(width),
            height=int(height),
            params=[float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
        )
        refinement.refine_focal_length = False
    refinement.refine_extra_params = False
    found = pycolmap.estimate_and_refine_absolute_pose(
        np.ascontiguousarray(pixels, dtype=np.float64),
        np.ascontiguousarray(points3d, dtype=np.float64),
        camera,
        estimation,
        refinement,
    )
    if found is None or found["num_inliers"] < min_inliers:
        return None
    # pycolmap refines the camera in place; its pose is world-to-camera.
    world_to_camera = np.eye(4)
    world_to_camera[:3, :4] = found["cam_from_world"].matrix()
    inliers = np.asarray(found["inlier_mask"], dtype=bool)
    if K is None:
        focal = float(camera.params[0])
        used = np.array([[focal, 0, width / 2.0], [0, focal, height / 2.0], [0, 0, 1.0]])
    else:
        used = np.asarray(K, dtype=np.float64)
    if not (np.isfinite(world_to_camera).all() and np.isfinite(used).all() and used[0, 0] > 0):
        return None
    return PoseEstimate(np.linalg.inv(world_to_camera), inliers), used


def estimate_pose_unknown_focal(
    points3d: np.ndarray,
    pixels: np.ndarray,
    image_size: tuple[int, int],
    *,
    initial_focal: float,
    reprojection_px: float = 4.0,
    min_inliers: int = 12,
    seed: int = 0,
) -> tuple[PoseEstimate, float] | None:
    """Pose and focal length of an uncalibrated camera (see :func:`estimate_pose_colmap`)."""
    found = estimate_pose_colmap(
        points3d,
        pixels,
        image_size,
        initial_focal=initial_focal,
        reprojection_px=reprojection_px,
        min_inliers=min_inliers,
        seed=seed,
    )
    return None if found is None else (found[0], float(found[1][0, 0]))


def triangulate_centre(
    points3d: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    initial: np.ndarray,
    *,
    max_pairs: int = 2000,
    seed: int = 0,
    loss_scale: float = 0.01,
) -> PoseEstimate:
    """The camera centre from angular relations between matched points, then its orientation.

    ``initial`` is a starting centre (e.g. the winning map scan's). Inliers: matches whose
    ray, after alignment, is within 2° of the direction to their 3-D point.
    """
    n = len(points3d)
    rng = np.random.default_rng(seed)
    i, j = np.triu_indices(n, k=1)
    if len(i) > max_pairs:
        keep = rng.choice(len(i), max_pairs, replace=False)
        i, j = i[keep], j[keep]
    rays = bearings(pixels, K)
    cos_theta = np.einsum("ij,ij->i", rays[i], rays[j])

    def residuals(centre: np.ndarray) -> np.ndarray:
        a = points3d[i] - centre
        b = points3d[j] - centre
        cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        return cos - cos_theta

    from scipy.optimize import least_squares  # half a second to import: only here

    fit = least_squares(
        residuals, np.asarray(initial, dtype=np.float64), loss="soft_l1", f_scale=loss_scale
    )
    centre = fit.x
    directions = points3d - centre
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    rotation, inliers = _robust_orientation(rays, directions, np.radians(2.0))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, centre
    return PoseEstimate(pose, inliers)
