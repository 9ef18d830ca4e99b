"""A followed frame matched by projection, as ORB-SLAM's tracking does it: the expected images'
3-D points projected with the tracker's predicted pose, each compared with the query features
in a window around its projection (:mod:`visloc.matching.guided`), then the pose refined from
the prediction on those 2D-3D matches (:func:`visloc.geometry.pose.refine_pose`) — no
retrieval, no vote, no two-view model, no RANSAC. Each expected image's inliers are its matches
the pose explains; the pose's floor (``pose.min_inliers``), the scene's floor
(``decision.min_inliers``) and the near-view rule of the verified follow then judge the frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visloc.features.registry import LocalFeature
from visloc.geometry.places import view_is_near
from visloc.geometry.pose import refine_pose
from visloc.geometry.rgbd import project
from visloc.matching.guided import guided_matches
from visloc.methods.placevote.answer import Verified
from visloc.methods.placevote.decision import shows_scene
from visloc.methods.placevote.options import VislocOptions
from visloc.methods.placevote.pose import pnp_pose, query_camera
from visloc.methods.placevote.prepared import PreparedMap
from visloc.methods.placevote.search import ImageMatches
from visloc.store import MapData
from visloc.types import Camera, CameraPose, Features


@dataclass(frozen=True)
class Guided:
    """A frame followed by projection: the expected images' matches (inliers: those the pose
    explains), the view among them and the pose."""

    verified: list[Verified]
    view: Verified
    camera_pose: CameraPose


def guided_follow(
    prepared: PreparedMap,
    map_data: MapData,
    feature: LocalFeature,
    options: VislocOptions,
    query: tuple[np.ndarray, Features, tuple[int, ...], Camera | None],
    ids: np.ndarray,
    predicted: np.ndarray,
) -> Guided | None:
    """The frame (its matched rows, features, image shape and camera) matched by projection
    into the expected images ``ids`` from the ``predicted`` camera-to-world pose; None where
    the camera is unknown, too few matches agree on a pose, none of the images shows the
    scene above the floor, or the pose lies farther from the view than a near view may."""
    matched, features, shape, camera = query
    K, source = query_camera(camera, prepared.images[int(ids[0])], _size(shape), options.pose)
    if K is None:
        return None  # an estimated focal needs the searched path's pose
    stored = map_data.features_of([int(i) for i in ids])
    if any(stored[int(i)].points3d is None for i in ids):
        return None
    # Every expected image's points at once: a query feature goes to the nearest of them.
    points = np.concatenate([np.asarray(stored[int(i)].points3d, np.float64) for i in ids])
    sizes = [len(stored[int(i)].keypoints) for i in ids]
    image_of = np.repeat(np.arange(len(ids)), sizes)
    starts = np.r_[0, np.cumsum(sizes)]
    rows = np.concatenate([_rows(feature, stored[int(i)].descriptors) for i in ids])
    pixels, _ = project(points, predicted, K)
    # A window, then twice as wide where its matches give no pose (ORB-SLAM's retry): a
    # prediction that is off costs a second look, a good one keeps the candidates few.
    for widening in (1.0, 2.0):
        map_rows, query_rows = guided_matches(
            pixels,
            rows,
            features.keypoints,
            matched,
            radius_px=widening * options.follow.window * max(shape[:2]),
            ratio_squared=prepared.verification.ratio_squared,
        )
        if len(map_rows) < options.pose.min_inliers:
            continue
        found = refine_pose(
            points[map_rows],
            features.keypoints[query_rows, :2],
            K,
            predicted,
            reprojection_px=options.pose.reprojection_px,
        )
        if int(found.inliers.sum()) >= options.pose.min_inliers:
            break
    else:
        return None
    verified = []
    for k in range(len(ids)):
        mine = image_of[map_rows] == k
        matches = ImageMatches(
            int(ids[k]),
            query_rows[mine],
            map_rows[mine] - starts[k],
            found.inliers[mine],
            points[map_rows[mine]],
        )
        verified.append(Verified(k, matches))
    # The view: of the images that show the scene from near the pose, the one with most
    # inliers (ties: the most likely); none near, and the scene is seen from elsewhere.
    near = [
        v
        for v in verified
        if shows_scene(v.count, options.decision)
        and view_is_near(found.camera_to_world, prepared.images[int(ids[v.position])].pose)
    ]
    if not near:
        return None
    view = max(near, key=lambda v: v.count)
    pose = pnp_pose(found.camera_to_world, int(found.inliers.sum()), K, source, options.pose)
    return Guided(verified, view, pose)


def _size(shape: tuple[int, ...]) -> tuple[int, int]:
    return int(shape[1]), int(shape[0])


def _rows(feature: LocalFeature, descriptors: np.ndarray) -> np.ndarray:
    """Stored descriptors as the query's matched rows are: packed bits, or unit rows."""
    return descriptors if feature.binary else feature.unit_rows(descriptors, 1.0)
