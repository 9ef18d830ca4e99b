"""The default's metric pose: the verified images' 2D-3D matches pooled, then pycolmap's
LO-RANSAC and refinement with the query camera (given, the view's, or estimated)."""

from __future__ import annotations

import numpy as np

from visloc.geometry.calibration import scaled_intrinsics
from visloc.geometry.pose import estimate_pose_colmap
from visloc.methods.placevote.options import PoseOptions
from visloc.methods.placevote.search import ImageMatches
from visloc.store.records import StoredImage
from visloc.types import Camera, CameraPose, CameraSource, Features


def query_camera(
    camera: Camera | None, view: StoredImage, size: tuple[int, int], options: PoseOptions
) -> tuple[np.ndarray | None, CameraSource]:
    """The query's K and where it comes from: its own (given, EXIF); else with
    ``pose.unknown_camera = "map"`` the view's, scaled to the query's ``size`` (width,
    height) — (None, "map") where the aspect differs (a crop, a panorama: unknown); else
    (None, "estimated"), the focal length to be estimated with the pose."""
    if camera is not None:
        return camera.matrix(), camera.source
    if options.unknown_camera == "map" and view.intrinsics is not None:
        return scaled_intrinsics(view.intrinsics, (view.width, view.height), size), "map"
    return None, "estimated"


def unknown_camera(
    camera: Camera | None, view: StoredImage, size: tuple[int, int], options: PoseOptions
) -> str | None:
    """Why no metric pose can be had for a query of ``size`` (width, height): its camera is
    not known and the map's does not fit it (:func:`query_camera`); None where it can."""
    K, source = query_camera(camera, view, size, options)
    if K is not None or source != "map":
        return None
    return (
        f"unknown camera: the query is {size[0]}x{size[1]}, the map's camera "
        f"{view.width}x{view.height}, another aspect (give its focal length: --focal)"
    )


def pose_from_matches(
    features: Features,
    shape: tuple[int, ...],
    camera: Camera | None,
    verified: list[ImageMatches],
    view: StoredImage,
    options: PoseOptions,
) -> CameraPose | None:
    """The camera pose from the verified images' 2D-3D matches (one 3-D point per query
    feature: its match in the image with most inliers); None below ``options.min_inliers``,
    or where the query's camera is unknown and the view's does not fit its size
    (:func:`query_camera`)."""
    height, width = shape[:2]
    pooled_rows, pooled_points = [np.zeros(0, np.int64)], [np.zeros((0, 3))]
    for matches in sorted(verified, key=lambda m: -int(m.inliers.sum())):
        points = matches.points3d
        if points is None:
            continue
        keep = matches.inliers if options.matches == "inliers" else slice(None)
        pooled_rows.append(matches.query_rows[keep])
        pooled_points.append(points[keep])
    all_rows = np.concatenate(pooled_rows).astype(np.int64)
    all_points = np.concatenate(pooled_points).astype(np.float64)
    finite = np.isfinite(all_points).all(axis=1)
    all_rows, all_points = all_rows[finite], all_points[finite]
    # A query feature's first match wins: the one in the image with most inliers.
    rows, first = np.unique(all_rows, return_index=True)
    if len(rows) < options.min_inliers:
        return None
    world = all_points[first]
    pixels = features.keypoints[rows, :2].astype(np.float64)
    K, source = query_camera(camera, view, (width, height), options)
    if K is None and source == "map":
        return None  # the map's camera, but not for an image of this size
    found = estimate_pose_colmap(
        world,
        pixels,
        (width, height),
        K=K,
        initial_focal=1.2 * max(width, height),
        reprojection_px=options.reprojection_px,
        min_inliers=options.min_inliers,
    )
    if found is None:
        return None
    estimate, used = found
    return pnp_pose(estimate.camera_to_world, int(estimate.inliers.sum()), used, source, options)


def no_pose(options: PoseOptions) -> str:
    """Why a map with 3-D gave no pose once one was tried (details "pose")."""
    return (
        f"no pose: fewer than {options.min_inliers} of the matched map points agree with one "
        "camera pose (pose.min_inliers)"
    )


def pnp_pose(
    camera_to_world: np.ndarray,
    inliers: int,
    K: np.ndarray,
    source: CameraSource,
    options: PoseOptions,
) -> CameraPose:
    """A metric pose from 2D-3D matches as answered: its confidence how far its inliers are
    above the chance level (``pose.min_inliers``, measured on other buildings), up to 3x."""
    return CameraPose.of(
        camera_to_world,
        estimator="pnp",
        inliers=inliers,
        K=K,
        camera=source,
        confidence=float(min(1.0, inliers / (3.0 * options.min_inliers))),
    )
