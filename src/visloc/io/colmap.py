"""COLMAP sparse models in, and COLMAP's conventions for the way out
(:mod:`visloc.mapping.export` writes a map as a model).

In: any COLMAP model pycolmap reads (text or binary), as posed images with their 2-D
observations of triangulated points, for the ``colmap`` layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import DatasetError, NotFoundError


def colmap_pose(camera_to_world: np.ndarray) -> str:
    """A camera-to-world pose as COLMAP writes it: world-to-camera ``QW QX QY QZ TX TY TZ``."""
    from scipy.spatial.transform import Rotation  # half a second to import: only here

    world_to_camera = np.linalg.inv(np.asarray(camera_to_world, np.float64))
    x, y, z, w = Rotation.from_matrix(world_to_camera[:3, :3]).as_quat()
    return " ".join(f"{v:.12f}" for v in (w, x, y, z, *world_to_camera[:3, 3]))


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


def model_images(model: Any) -> list[ModelImage]:  # a pycolmap.Reconstruction (no stubs)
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
