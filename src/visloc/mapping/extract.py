"""Feature extraction of one dataset image: decode, describe, look up depth, extras."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from visloc.engine.heap import retain_freed_memory
from visloc.errors import ImageError
from visloc.features import extract_features
from visloc.features.options import FeatureSettings
from visloc.geometry.rgbd import back_project, colour_to_depth_pixels, sample_depth, to_world
from visloc.io.images import decode_image, load_depth, read_image_bytes
from visloc.io.layouts import ImageRecord
from visloc.types import Features

#: Per-image stages run beside the features (e.g. a method's colour signature), by name.
PerImage = dict[str, Callable[[np.ndarray], Any]]


@dataclass(frozen=True)
class ExtractedImage:
    """One image after feature extraction (or the reason it was skipped).

    ``features.points3d`` are camera-frame points here (NaN without depth); the build moves
    them into the world once the image's pose is known (:func:`in_world`).
    """

    record: ImageRecord
    features: Features | None
    width: int = 0
    height: int = 0
    content_hash: str = ""
    skipped: str | None = None
    extras: dict[str, Any] = dataclasses.field(default_factory=dict)


def extract_image(
    record: ImageRecord,
    settings: FeatureSettings,
    skip_bad_images: bool = False,
    per_image: PerImage | None = None,
) -> ExtractedImage:
    """Read, decode and describe one image; too few features marks it skipped."""
    retain_freed_memory()  # in the process that runs it (a pool thread's or a cluster worker's)
    data = read_image_bytes(record.path)
    try:
        rgb = decode_image(data, name=record.name, max_pixels=settings.image.max_pixels)
    except ImageError as exc:
        if not skip_bad_images:
            raise ImageError(f"{exc}; --skip-bad leaves unreadable images out") from None
        # The summary names the image beside its reason: the reason without the name.
        reason = str(exc).removeprefix(f"{record.name}: ")
        return ExtractedImage(record, None, skipped=reason)
    features = extract_features(rgb, settings)
    digest = hashlib.sha256(data).hexdigest()
    height, width = rgb.shape[:2]
    if len(features) < settings.min_features:
        reason = f"{len(features)} features < {settings.min_features}"
        return ExtractedImage(record, None, width, height, digest, skipped=reason)
    if record.depth_path is not None and record.intrinsics is not None:
        features = with_camera_points(
            features,
            rgb,
            load_depth(record.depth_path),
            record.intrinsics,
            depth_K=record.depth_intrinsics,
            depth_scale=record.depth_scale,
        )
    elif record.model_points is not None and record.pose is not None:
        features = with_model_points(features, rgb, record.model_points, record.pose)
    extras = {name: stage(rgb) for name, stage in (per_image or {}).items()}
    return ExtractedImage(record, features, width, height, digest, extras=extras)


#: A keypoint takes a reconstruction's 3-D point observed within this many pixels of it.
MODEL_POINT_RADIUS_PX = 2.0


def with_model_points(
    features: Features, rgb: np.ndarray, observations: np.ndarray, camera_to_world: np.ndarray
) -> Features:
    """The features with camera-frame 3-D points from a reconstruction's observations: each
    keypoint takes the world point of the nearest observation within
    :data:`MODEL_POINT_RADIUS_PX` (NaN where none), moved into the camera frame (the build
    moves every image's points into the world with its pose)."""
    from scipy.spatial import cKDTree

    points = np.full((len(features), 3), np.nan, np.float32)
    if len(observations) and len(features):
        distance, nearest = cKDTree(observations[:, :2]).query(
            features.keypoints[:, :2].astype(np.float64), distance_upper_bound=MODEL_POINT_RADIUS_PX
        )
        found = np.isfinite(distance)
        world = observations[nearest[found], 2:5]
        world_to_camera = np.linalg.inv(np.asarray(camera_to_world, np.float64))
        points[found] = to_world(world, world_to_camera).astype(np.float32)
    return dataclasses.replace(features, points3d=points, colours=keypoint_colours(features, rgb))


def with_camera_points(
    features: Features,
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    depth_K: np.ndarray | None = None,
    depth_scale: float = 1000.0,
) -> Features:
    """The features with each keypoint's camera-frame 3-D point (NaN where depth is invalid)
    and colour.

    Depth is looked up (median of a 3x3 window) where the keypoint's colour ray meets the depth
    image — through ``depth_K`` when the depth camera has its own, else at the same relative
    position — and back-projected with the colour camera's K.
    """
    pixels = features.keypoints[:, :2].astype(np.float64)
    if depth_K is not None:
        at = colour_to_depth_pixels(pixels, K, depth_K)
    else:
        at = pixels * np.array([depth.shape[1] / rgb.shape[1], depth.shape[0] / rgb.shape[0]])
    metres = sample_depth(depth, at, scale=1.0 / depth_scale)
    points = back_project(pixels, metres, K).astype(np.float32)
    return dataclasses.replace(features, points3d=points, colours=keypoint_colours(features, rgb))


def keypoint_colours(features: Features, rgb: np.ndarray) -> np.ndarray:
    """The RGB colour under each keypoint (its nearest pixel)."""
    at = np.rint(features.keypoints[:, :2]).astype(np.int64)
    at = np.clip(at, 0, [rgb.shape[1] - 1, rgb.shape[0] - 1])
    return rgb[at[:, 1], at[:, 0]].astype(np.uint8)


def in_world(extracted: ExtractedImage, camera_to_world: np.ndarray | None) -> ExtractedImage:
    """The image with its pose set and its camera-frame points moved into the world."""
    record = dataclasses.replace(extracted.record, pose=camera_to_world)
    features = extracted.features
    if features is not None and features.points3d is not None and camera_to_world is not None:
        world = to_world(features.points3d.astype(np.float64), camera_to_world)
        features = dataclasses.replace(features, points3d=world.astype(np.float32))
    return dataclasses.replace(extracted, record=record, features=features)
