"""A map written as a COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``):
one PINHOLE camera per distinct K, each image's world-to-camera pose and its keypoints, and
(where the map has 3-D) its points merged across neighbouring views into tracks
(:mod:`visloc.mapping.tracks`), so that COLMAP can refine, triangulate more or merge.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import DatasetError
from visloc.features.options import FeatureSettings
from visloc.features.registry import local_feature
from visloc.geometry.places import nearest_rotation
from visloc.io.colmap import PIXEL_CENTRE, colmap_pose
from visloc.mapping.tracks import (
    TrackOptions,
    Tracks,
    View,
    build_tracks,
    match_pairs,
    neighbour_pairs,
)
from visloc.store import MapData
from visloc.store.records import StoredImage


def export_model(
    map_data: MapData,
    folder: Path,
    options: TrackOptions | None = None,
    workers: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Write the map as a COLMAP text model into ``folder``; what was written.

    Where the map has 3-D, the points neighbouring views share are merged into tracks
    (:mod:`visloc.mapping.tracks`), each with its mean reprojection error; ``progress``
    follows the view pairs matched."""
    options = options or TrackOptions()
    images = [i for i in map_data.images if i.pose is not None]
    if not images:
        raise DatasetError(f"map {map_data.info.name!r} has no poses to export")
    folder.mkdir(parents=True, exist_ok=True)
    Ks = [
        np.asarray(i.intrinsics if i.intrinsics is not None else _default_intrinsics(i))
        for i in images
    ]
    views, colours = _views(map_data, images, Ks)
    feature = local_feature(FeatureSettings.from_dict(map_data.info.feature_options).extractor)
    # Only views that both have 3-D can share a point.
    has_points = np.array([v.points3d is not None for v in views])
    pairs = neighbour_pairs(np.stack([v.pose for v in views]), options)
    pairs = pairs[has_points[pairs].all(axis=1)]
    matches = match_pairs(
        views, pairs, lambda n: map_data.features[images[n].id], feature, options, workers,
        progress,
    )  # fmt: skip
    tracks = build_tracks(views, pairs, matches, options)
    camera_lines, camera_of = _camera_lines(images, Ks)
    image_lines = []
    for n, image in enumerate(images):
        ids = np.full(len(views[n].keypoints), -1, np.int64)
        mine = (tracks.view == n) & (tracks.point >= 0)
        ids[tracks.keypoint[mine]] = tracks.point[mine] + 1
        image_lines.append(f"{n + 1} {colmap_pose(views[n].pose)} {camera_of[n]} {image.name}")
        xy = views[n].keypoints[:, :2].astype(np.float64) + PIXEL_CENTRE
        image_lines.append(
            " ".join(
                f"{x:.3f} {y:.3f} {i}" for (x, y), i in zip(xy.tolist(), ids.tolist(), strict=True)
            )
        )
    _write_text(folder, camera_lines, image_lines, _point_lines(tracks, colours))
    return {
        "cameras": len(camera_lines),
        "images": len(images),
        "points3D": len(tracks.length),
        "mean_track_length": round(tracks.mean_length, 3),
        "view_pairs": len(pairs),
    }


def _views(
    map_data: MapData, images: list[StoredImage], Ks: list[np.ndarray]
) -> tuple[list[View], list[np.ndarray | None]]:
    """Each image's pose, K, keypoints and points, and its points' colours; features read a
    block at a time (descriptors are not kept: the matching reads them again, cached)."""
    views, colours = [], []
    for start in range(0, len(images), 256):
        block = images[start : start + 256]
        features = map_data.features_of([i.id for i in block])
        for image, K in zip(block, Ks[start : start + 256], strict=True):
            found = features[image.id]
            views.append(View(_rigid(image.pose), K, found.keypoints, found.points3d))
            colours.append(found.colours)
    return views, colours


def _rigid(pose: np.ndarray | None) -> np.ndarray:
    """A pose with its rotation made exactly orthonormal (recorded poses, 7-Scenes' among
    them, are a little off), as COLMAP's quaternion reads it: the errors written are the ones
    COLMAP computes."""
    rigid = np.array(pose, np.float64)
    rigid[:3, :3] = nearest_rotation(rigid[:3, :3])
    return rigid


def _camera_lines(images: list[StoredImage], Ks: list[np.ndarray]) -> tuple[list[str], list[int]]:
    """One PINHOLE camera per distinct size and K, and each image's camera id."""
    cameras: dict[tuple[Any, ...], int] = {}
    lines, camera_of = [], []
    for image, K in zip(images, Ks, strict=True):
        key = (image.width, image.height, *np.round(K[[0, 1, 0, 1], [0, 1, 2, 2]], 6).tolist())
        if key not in cameras:
            cameras[key] = len(cameras) + 1
            fx, fy, cx, cy = key[2:]
            cx, cy = cx + PIXEL_CENTRE, cy + PIXEL_CENTRE
            lines.append(f"{cameras[key]} PINHOLE {image.width} {image.height} {fx} {fy} {cx} {cy}")
        camera_of.append(cameras[key])
    return lines, camera_of


def _point_lines(tracks: Tracks, colours: list[np.ndarray | None]) -> list[str]:
    """points3D.txt's lines: position, colour (the observations' mean), error, track."""
    kept = np.flatnonzero(tracks.point >= 0)
    kept = kept[np.argsort(tracks.point[kept], kind="stable")]
    grey = np.full(3, 128.0)
    rgb = np.stack(
        [
            colours[v][k].astype(np.float64) if colours[v] is not None else grey
            for v, k in zip(tracks.view[kept].tolist(), tracks.keypoint[kept].tolist(), strict=True)
        ]
    ) if len(kept) else np.zeros((0, 3))  # fmt: skip
    bounds = np.searchsorted(tracks.point[kept], np.arange(len(tracks.length) + 1))
    lines = []
    for p, (x, y, z) in enumerate(tracks.xyz.tolist()):
        members = slice(bounds[p], bounds[p + 1])
        red, green, blue = np.round(rgb[members].mean(axis=0)).astype(int).tolist()
        track = " ".join(
            f"{v + 1} {k}"
            for v, k in zip(
                tracks.view[kept[members]].tolist(), tracks.keypoint[kept[members]].tolist(),
                strict=True,
            )
        )  # fmt: skip
        lines.append(
            f"{p + 1} {x:.6f} {y:.6f} {z:.6f} {red} {green} {blue} {tracks.error_px[p]:.4f} {track}"
        )
    return lines


def _write_text(
    folder: Path, camera_lines: list[str], image_lines: list[str], point_lines: list[str]
) -> None:
    (folder / "cameras.txt").write_text(
        "# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]\n" + "\n".join(camera_lines) + "\n"
    )
    (folder / "images.txt").write_text(
        "# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME / POINTS2D[] as (X Y POINT3D_ID)\n"
        + "\n".join(image_lines)
        + "\n"
    )
    (folder / "points3D.txt").write_text(
        "# POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID POINT2D_IDX)\n"
        + "\n".join(point_lines)
        + "\n"
    )


def _default_intrinsics(image: StoredImage) -> np.ndarray:
    # A map without intrinsics (folders of photos): a centred camera with a 60° field of view.
    focal = 0.5 * max(image.width, image.height) / np.tan(np.radians(30))
    return np.array([[focal, 0, image.width / 2], [0, focal, image.height / 2], [0, 0, 1]])


#: Version of the place graph's JSON.
PLACE_GRAPH_SCHEMA = "visloc.places/1"


def place_graph(map_data: MapData) -> dict[str, Any]:
    """A map's places and edges as plain JSON types (``map export --graph``): each place's
    name, image count and centre (places made from poses), each edge's places and weight, and
    how the build found the edges."""
    name = {p.id: p.name for p in map_data.places}
    counts: dict[int, int] = {}
    for image in map_data.images:
        counts[image.place_id] = counts.get(image.place_id, 0) + 1
    return {
        "schema": PLACE_GRAPH_SCHEMA,
        "map": map_data.info.name,
        "places": [
            {"name": p.name, "images": counts.get(p.id, 0), "centre": p.attributes.get("centre")}
            for p in map_data.places
        ],
        "edges": [
            {"place": name[a], "neighbour": name[b], "weight": float(w)}
            for a, b, w in map_data.edges
        ],
        "edges_by": map_data.info.summary.get("edges_by") or {"layout": len(map_data.edges)},
    }
