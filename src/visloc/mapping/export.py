"""A map written as a COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``):
one PINHOLE camera per distinct K, each image's world-to-camera pose and its keypoints, and
every keypoint's world point (where the map has 3-D) as a 3-D point observed by that keypoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import DatasetError
from visloc.io.colmap import PIXEL_CENTRE, colmap_pose
from visloc.store import MapData
from visloc.store.records import StoredImage


def export_model(map_data: MapData, folder: Path) -> dict[str, int]:
    """Write the map as a COLMAP text model into ``folder``; what was written."""
    images = [i for i in map_data.images if i.pose is not None]
    if not images:
        raise DatasetError(f"map {map_data.info.name!r} has no poses to export")
    folder.mkdir(parents=True, exist_ok=True)
    cameras: dict[tuple[Any, ...], int] = {}
    camera_lines, image_lines, point_lines = [], [], []
    next_point = 1
    for number, image in enumerate(images, 1):
        K = np.asarray(
            image.intrinsics if image.intrinsics is not None else _default_intrinsics(image)
        )
        key = (image.width, image.height, *np.round(K[[0, 1, 0, 1], [0, 1, 2, 2]], 6).tolist())
        if key not in cameras:
            cameras[key] = len(cameras) + 1
            fx, fy, cx, cy = key[2:]
            cx, cy = cx + PIXEL_CENTRE, cy + PIXEL_CENTRE
            camera_lines.append(
                f"{cameras[key]} PINHOLE {image.width} {image.height} {fx} {fy} {cx} {cy}"
            )
        features = map_data.features_of([image.id])[image.id]
        ids = np.full(len(features), -1, np.int64)
        if features.points3d is not None:
            valid = np.flatnonzero(np.isfinite(features.points3d).all(axis=1))
            ids[valid] = np.arange(next_point, next_point + len(valid))
            colours = (
                features.colours[valid]
                if features.colours is not None
                else np.full((len(valid), 3), 128, np.uint8)
            )
            for k, point_id, xyz, rgb in zip(
                valid.tolist(),
                ids[valid].tolist(),
                features.points3d[valid].tolist(),
                colours.tolist(),
                strict=True,
            ):
                x, y, z = xyz
                red, green, blue = rgb
                point_lines.append(
                    f"{point_id} {x:.6f} {y:.6f} {z:.6f} {red} {green} {blue} 0 {number} {k}"
                )
            next_point += len(valid)
        pose = np.asarray(image.pose)  # every exported image has one
        image_lines.append(f"{number} {colmap_pose(pose)} {cameras[key]} {image.name}")
        xy = features.keypoints[:, :2].astype(np.float64) + PIXEL_CENTRE
        image_lines.append(
            " ".join(
                f"{x:.3f} {y:.3f} {i}" for (x, y), i in zip(xy.tolist(), ids.tolist(), strict=True)
            )
        )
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
    return {"cameras": len(cameras), "images": len(images), "points3D": next_point - 1}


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
