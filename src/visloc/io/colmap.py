"""COLMAP sparse models in and out.

Out: a visloc map with poses as a text model (``cameras.txt``, ``images.txt``,
``points3D.txt``): one PINHOLE camera per distinct K, each image's world-to-camera pose and its
keypoints, and every keypoint's world point (where the map has 3-D) as a 3-D point observed by
that keypoint. In: any COLMAP model pycolmap reads (text or binary), as posed images with
their 2-D observations of triangulated points, for the ``colmap`` layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from visloc.errors import DatasetError, NotFoundError

if TYPE_CHECKING:
    from visloc.store import MapData


def colmap_pose(camera_to_world: np.ndarray) -> str:
    """A camera-to-world pose as COLMAP writes it: world-to-camera ``QW QX QY QZ TX TY TZ``."""
    from scipy.spatial.transform import Rotation  # half a second to import: only here

    world_to_camera = np.linalg.inv(np.asarray(camera_to_world, np.float64))
    x, y, z, w = Rotation.from_matrix(world_to_camera[:3, :3]).as_quat()
    return " ".join(f"{v:.12f}" for v in (w, x, y, z, *world_to_camera[:3, 3]))


def export_model(map_data: MapData, folder: Path) -> dict[str, int]:
    """Write the map as a COLMAP text model into ``folder``; what was written."""
    images = [i for i in map_data.images if i.pose is not None]
    if not images:
        raise DatasetError(f"map {map_data.info.name!r} has no poses to export")
    folder.mkdir(parents=True, exist_ok=True)
    cameras: dict[tuple, int] = {}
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
        image_lines.append(f"{number} {colmap_pose(image.pose)} {cameras[key]} {image.name}")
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


def _default_intrinsics(image) -> np.ndarray:
    # A map without intrinsics (folders of photos): a centred camera with a 60° field of view.
    focal = 0.5 * max(image.width, image.height) / np.tan(np.radians(30))
    return np.array([[focal, 0, image.width / 2], [0, focal, image.height / 2], [0, 0, 1]])


#: Camera models without distortion, which a 3x3 K describes.
PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
#: COLMAP puts pixel (0, 0)'s centre at (0.5, 0.5); OpenCV, and visloc, at (0, 0).
PIXEL_CENTRE = 0.5


@dataclass(frozen=True)
class ModelImage:
    """One registered image of a COLMAP model."""

    name: str
    K: np.ndarray
    width: int
    height: int
    camera_to_world: np.ndarray
    #: (N, 5): pixel x, y and world X, Y, Z of the image's observations of 3-D points.
    observations: np.ndarray


def read_model(path: Path) -> list[ModelImage]:
    """The registered images of a COLMAP model folder (text or binary), by name."""
    import pycolmap

    if not path.is_dir():
        raise NotFoundError(f"no COLMAP model folder at {path}")
    try:
        model = pycolmap.Reconstruction(str(path))
    except Exception as exc:  # pycolmap raises RuntimeError/ValueError by build
        raise DatasetError(f"{path} is not a COLMAP model: {exc}") from exc
    found = model_images(model)
    if not found:
        raise DatasetError(f"{path}: the model has no registered image")
    return found


def model_images(model) -> list[ModelImage]:
    """The registered images of a ``pycolmap.Reconstruction``, by name, in visloc's pixel
    convention."""
    found = []
    for image_id in model.reg_image_ids():
        image = model.image(image_id)
        camera = model.camera(image.camera_id)
        if camera.model_name not in PINHOLE_MODELS:
            raise DatasetError(
                f"{image.name}: camera model {camera.model_name} has lens distortion; undistort "
                "the model first (colmap image_undistorter) and import that"
            )
        cam_from_world = image.cam_from_world()
        pose = np.linalg.inv(np.vstack([np.asarray(cam_from_world.matrix()), [0, 0, 0, 1]]))
        rows = [
            (*(np.asarray(p.xy) - PIXEL_CENTRE), *model.point3D(p.point3D_id).xyz)
            for p in image.points2D
            if p.has_point3D()
        ]
        K = np.asarray(camera.calibration_matrix(), np.float64)
        K[:2, 2] -= PIXEL_CENTRE
        found.append(
            ModelImage(
                image.name,
                K,
                int(camera.width),
                int(camera.height),
                pose,
                np.array(rows, np.float64).reshape(-1, 5),
            )
        )
    return sorted(found, key=lambda m: m.name)
