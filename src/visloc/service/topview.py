"""What the service's page draws: a map's top view as JSON, and thumbnails of its views."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from visloc.errors import ImageError, NotFoundError
from visloc.geometry.places import top_view_basis
from visloc.io.images import decode_reduced, read_image_bytes
from visloc.store import MapData, StoredImage

#: Thumbnails are at most this many pixels on their longer side.
THUMBNAIL_SIDE = 240


def top_view(map_data: MapData) -> dict[str, Any]:
    """The map seen from above: every image's 2-D position and place, each place's centre,
    the trajectory (images in recorded order) where the map has poses, the place graph, and
    the projection (``origin``, ``axes``) a client applies to an estimated camera pose.

    Without poses the places are laid out on a circle, their images around them (a diagram
    of the graph, not a floor plan: ``metric`` says which).
    """
    images = sorted(map_data.images, key=lambda i: (i.place_id, i.sequence_index, i.id))
    place_index = {p.id: k for k, p in enumerate(map_data.places)}
    posed = all(i.pose is not None for i in images) and len(images) > 0
    if posed:
        poses = np.stack([np.asarray(i.pose, np.float64) for i in images])
        positions = poses[:, :3, 3]
        origin, axes = top_view_basis(positions, poses[:, :3, :3])
        xy = (positions - origin) @ axes.T
    else:
        origin, axes = np.zeros(3), np.eye(3)[[0, 2]]
        xy = _diagram(images, place_index, len(map_data.places))
    image_rows = [
        {"id": i.id, "name": i.name, "place": place_index[i.place_id], "x": x, "y": y}
        for i, (x, y) in zip(images, xy.round(4).tolist(), strict=True)
    ]
    members = np.array([place_index[i.place_id] for i in images], np.int64)
    places = []
    for k, place in enumerate(map_data.places):
        own = xy[members == k]
        centre = own.mean(axis=0) if len(own) else np.zeros(2)
        places.append({"name": place.name, "x": float(centre[0]), "y": float(centre[1])})
    trajectory = []
    if posed:
        order = sorted(range(len(images)), key=lambda k: (images[k].sequence_index, images[k].id))
        trajectory = [[float(xy[k, 0]), float(xy[k, 1])] for k in order]
    return {
        "name": map_data.info.name,
        "metric": posed,
        "origin": origin.tolist(),
        "axes": axes.tolist(),
        "images": image_rows,
        "places": places,
        "edges": [[place_index[a], place_index[b]] for a, b, _ in map_data.edges],
        "trajectory": trajectory,
    }


def _diagram(images: list[StoredImage], place_index: dict[int, int], n_places: int) -> np.ndarray:
    """Places on a unit circle, each place's images on a small circle around it."""
    angle = 2 * np.pi * np.arange(max(n_places, 1)) / max(n_places, 1)
    centres = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    members = np.array([place_index[i.place_id] for i in images], np.int64)
    xy = centres[members].copy()
    radius = 0.6 * np.sin(np.pi / max(n_places, 2))
    for k in range(n_places):
        own = np.flatnonzero(members == k)
        around = 2 * np.pi * np.arange(len(own)) / max(len(own), 1)
        xy[own] += radius * np.stack([np.cos(around), np.sin(around)], axis=1)
    return xy


def thumbnail(map_data: MapData, image_id: int) -> bytes:
    """A small JPEG of a map image, read from where the map was built from."""
    image = next((i for i in map_data.images if i.id == image_id), None)
    if image is None:
        raise NotFoundError(f"the map has no image {image_id}")
    try:
        data = read_image_bytes(image.path)
    except NotFoundError as exc:
        raise NotFoundError(f"the image file of view {image_id} is no longer on disk") from exc
    rgb, _ = decode_reduced(data, name=image.name, reduce_to=THUMBNAIL_SIDE)
    scale = THUMBNAIL_SIDE / max(rgb.shape[:2])
    if scale < 1:
        size = (max(1, round(rgb.shape[1] * scale)), max(1, round(rgb.shape[0] * scale)))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    ok, encoded = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ImageError(f"view {image_id} could not be encoded")
    return encoded.tobytes()
