"""A 3-D map from photos alone: structure from motion with pycolmap, as a build step.

COLMAP's own SIFT extraction and matching (exhaustive, or sequential for long sequences) feed
its incremental mapper on the map images; the largest reconstruction gives each registered
image its pose and each keypoint near a triangulated observation its 3-D point (the
``model_points`` of :class:`~visloc.io.layouts.ImageRecord`, as for an imported COLMAP model).
COLMAP's features are used for the reconstruction because its mapper is tuned to them; visloc
still describes every image with its own features for localization.

The reconstruction is up to scale. ``scale_from`` fixes it: ``poses`` (a similarity onto the
dataset's recorded poses, which then stay as ``truth_pose`` to measure against), ``depth``
(the median ratio of measured depth to reconstructed depth at the observations), a number
(metres between the first two registered images), or ``none`` (map units).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from visloc.config import bounded
from visloc.errors import DatasetError, OptionError
from visloc.geometry.places import nearest_rotation
from visloc.geometry.rgbd import to_world
from visloc.geometry.rigid import similarity
from visloc.io.colmap import model_images
from visloc.io.images import load_depth
from visloc.io.layouts import Dataset, ImageRecord
from visloc.io.layouts.base import NO_CAMERA


@dataclass(frozen=True)
class SfmOptions:
    """Structure from motion at build time (``map build --sfm``)."""

    enabled: bool = False
    matching: Literal["exhaustive", "sequential"] = "exhaustive"
    #: Sequential matching: each image against this many following ones.
    overlap: int = bounded(10, 1, 1000)
    #: COLMAP's SIFT: at most this many features per image, on images at most this large.
    max_features: int = bounded(4096, 100, 100_000)
    max_image_size: int = bounded(1600, 100, 10_000)
    #: "none", "poses", "depth", or metres between the first two registered images.
    scale_from: str = "none"


def _scale_choice(text: str) -> float | str:
    if text in ("none", "poses", "depth"):
        return text
    try:
        metres = float(text)
    except ValueError:
        metres = float("nan")
    if not np.isfinite(metres) or metres <= 0:
        raise OptionError(f"sfm.scale_from is none, poses, depth or metres > 0, got {text[:40]!r}")
    return metres


def reconstruct(dataset: Dataset, options: SfmOptions) -> tuple[Dataset, dict[str, Any]]:
    """The dataset with poses, K and model points from a reconstruction of its images; images
    COLMAP could not register are left out (and counted)."""
    import pycolmap

    scale_from = _scale_choice(options.scale_from)
    pycolmap.logging.minloglevel = 2  # COLMAP's progress log is not ours to print
    records = dataset.images
    if len(records) < 2:
        raise DatasetError("structure from motion needs two images or more")
    with tempfile.TemporaryDirectory(prefix="visloc-sfm-") as work:
        work_dir = Path(work)
        images = work_dir / "images"
        images.mkdir()
        names = []
        for k, record in enumerate(records):
            name = f"{k:06d}{record.path.suffix.lower()}"
            os.symlink(record.path.resolve(), images / name)
            names.append(name)
        database = work_dir / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"  # undistorted frames: a K is what visloc stores
        known = shared_camera(records)
        if known is not None:  # the user's camera (--focal, --camera) as COLMAP's start
            reader.camera_params = ",".join(f"{v:.6g}" for v in known[[0, 1, 0, 1], [0, 1, 2, 2]])
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.max_image_size = options.max_image_size
        extraction.sift.max_num_features = options.max_features
        pycolmap.extract_features(
            database,
            images,
            image_names=names,
            camera_mode=pycolmap.CameraMode.SINGLE,
            reader_options=reader,
            extraction_options=extraction,
            device=pycolmap.Device.cpu,
        )
        if options.matching == "sequential":
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = options.overlap
            pairing.loop_detection = False
            pycolmap.match_sequential(database, pairing_options=pairing, device=pycolmap.Device.cpu)
        else:
            pycolmap.match_exhaustive(database, device=pycolmap.Device.cpu)
        models = pycolmap.incremental_mapping(database, images, work_dir / "sparse")
        if not models:
            raise DatasetError("structure from motion registered no images (too little overlap?)")
        model = max(models.values(), key=lambda m: m.num_reg_images())
        registered = {m.name: m for m in model_images(model)}
    by_name = dict(zip(names, records, strict=True))
    placed = []
    for name in sorted(registered):
        image, record = registered[name], by_name[name]
        placed.append(
            dataclasses.replace(
                record,
                pose=image.camera_to_world,
                intrinsics=image.K,
                model_points=image.observations,
                depth_path=None,
                truth_pose=record.pose if record.pose is not None else record.truth_pose,
            )
        )
    placed, scale = _fix_scale(placed, scale_from, [by_name[n] for n in sorted(registered)])
    summary = {
        "images": len(records),
        "registered": len(placed),
        "registered_share": round(len(placed) / len(records), 4),
        "points3D": int(model.num_points3D()),
        "scale_from": options.scale_from,
        "scale": scale,
        "features": "COLMAP SIFT (pycolmap), matching " + options.matching,
    }
    notes = [n for n in dataset.notes if n != NO_CAMERA]  # the reconstruction has a camera
    return dataclasses.replace(dataset, images=placed, notes=notes), summary


def shared_camera(records: list[ImageRecord]) -> np.ndarray | None:
    """The K every record shares, or None (none given, or several cameras)."""
    cameras = [r.intrinsics for r in records]
    first = cameras[0]
    if first is None or any(c is None or not np.array_equal(c, first) for c in cameras):
        return None
    return np.asarray(first, np.float64)


def _fix_scale(
    placed: list[Any], scale_from: float | str, originals: list[Any]
) -> tuple[list[Any], float]:
    """The records moved by a similarity (scale, rotation, translation) chosen by
    ``scale_from``; the scale applied."""
    if scale_from == "none":
        return placed, 1.0
    centres = np.stack([r.pose[:3, 3] for r in placed])
    rotation, translation = np.eye(3), np.zeros(3)
    if scale_from == "poses":
        truth = [r.truth_pose for r in placed]
        if any(t is None for t in truth) or len(placed) < 3:
            raise DatasetError("sfm.scale_from=poses needs recorded poses of 3 images or more")
        truth_centres = np.stack([t[:3, 3] for t in truth])
        scale, _, _ = similarity(centres, truth_centres)
        # The rotation from the cameras' orientations too: centres along a near-straight
        # path leave the rotation about that line undetermined.
        estimated = np.stack([r.pose[:3, :3] for r in placed])
        rotation = nearest_rotation(
            (np.stack([t[:3, :3] for t in truth]) @ estimated.transpose(0, 2, 1)).sum(axis=0)
        )
        translation = (truth_centres - scale * centres @ rotation.T).mean(axis=0)
    elif scale_from == "depth":
        scale = _depth_scale(placed, originals)
    else:
        gap = float(np.linalg.norm(centres[1] - centres[0]))
        if gap <= 0:
            raise DatasetError("the first two registered images are at the same place")
        scale = float(scale_from) / gap
    moved = []
    for record in placed:
        pose = record.pose.copy()
        pose[:3, :3] = rotation @ pose[:3, :3]
        pose[:3, 3] = scale * rotation @ pose[:3, 3] + translation
        points = record.model_points.copy()
        points[:, 2:5] = scale * points[:, 2:5] @ rotation.T + translation
        moved.append(dataclasses.replace(record, pose=pose, model_points=points))
    return moved, float(scale)


def _depth_scale(placed: list[Any], originals: list[Any]) -> float:
    """Median of measured over reconstructed depth at every observation with valid depth."""
    found: list[np.ndarray] = []
    for record, original in zip(placed, originals, strict=True):
        if original.depth_path is None:
            continue
        depth = load_depth(original.depth_path).astype(np.float64) / original.depth_scale
        camera = to_world(record.model_points[:, 2:5], np.linalg.inv(record.pose))
        pixels = np.rint(record.model_points[:, :2]).astype(np.int64)
        inside = (
            (pixels[:, 0] >= 0)
            & (pixels[:, 1] >= 0)
            & (pixels[:, 0] < depth.shape[1])
            & (pixels[:, 1] < depth.shape[0])
            & (camera[:, 2] > 0)
        )
        measured = depth[pixels[inside, 1], pixels[inside, 0]]
        valid = (measured > 0) & (measured < 20.0)  # 7-Scenes marks no depth 65.535 m
        found.append(measured[valid] / camera[inside][valid, 2])
    ratios = np.concatenate(found) if found else np.zeros(0)
    if len(ratios) < 10:
        raise DatasetError("sfm.scale_from=depth needs depth images where the points are seen")
    return float(np.median(ratios))
