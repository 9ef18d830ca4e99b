"""The ``tum`` layout: TUM RGB-D sequences — ``rgb.txt`` and ``depth.txt`` (timestamp, file),
``groundtruth.txt`` (timestamp tx ty tz qx qy qz qw, camera-to-world), depth PNGs in units of
1/5000 m. Colour frames are associated with the depth frame and the pose nearest in time."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from visloc.config import bounded
from visloc.errors import DatasetError
from visloc.io.layouts.base import (
    Dataset,
    ImageRecord,
    Query,
    pose_from_quaternion,
    require_folder,
)


@dataclass(frozen=True)
class TumOptions:
    """Which frames of a TUM RGB-D sequence are read, and with which camera."""

    stride: int = bounded(1, 1, 1_000_000)
    offset: int = bounded(0, 0, 1_000_000_000)
    #: Stop before this (associated) frame; None: the end.
    until: int | None = None
    #: The colour camera (pixels). TUM's sequences ship no intrinsics file; these are the
    #: defaults of its ROS driver, which its own tools assume for unrectified data.
    fx: float = bounded(525.0, 1.0, 1e6)
    fy: float = bounded(525.0, 1.0, 1e6)
    cx: float = bounded(319.5, 0.0, 1e6)
    cy: float = bounded(239.5, 0.0, 1e6)
    #: fx = fy override (like the 7-Scenes layout's --focal).
    focal: float | None = None
    #: Depth image units per metre.
    depth_scale: float = bounded(5000.0, 1e-6, 1e9)
    #: Largest time gap (seconds) between a colour frame and its depth frame or pose.
    max_difference: float = bounded(0.02, 0.0, 10.0)
    #: Set the recorded poses aside: the build registers the scans instead.
    ignore_poses: bool = False


def read_stamped(path: Path, columns: int) -> tuple[np.ndarray, list[list[str]]]:
    """Timestamps and the other columns of a TUM list file (``#`` comments skipped)."""
    if not path.is_file():
        raise DatasetError(f"no {path.name} in {path.parent}")
    stamps, rows = [], []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != columns + 1:
            raise DatasetError(
                f"{path}:{number}: expected {columns + 1} columns, got {len(fields)}"
            )
        try:
            stamps.append(float(fields[0]))
        except ValueError:
            raise DatasetError(f"{path}:{number}: not a timestamp: {fields[0][:40]!r}") from None
        rows.append(fields[1:])
    return np.array(stamps, np.float64), rows


def nearest(stamps: np.ndarray, targets: np.ndarray, max_difference: float) -> np.ndarray:
    """Index into ``stamps`` nearest each target in time, -1 where none is close enough."""
    if len(stamps) == 0:
        return np.full(len(targets), -1, np.int64)
    order = np.argsort(stamps, kind="stable")
    sorted_stamps = stamps[order]
    right = np.clip(np.searchsorted(sorted_stamps, targets), 1, len(stamps) - 1)
    left = right - 1
    if len(stamps) == 1:
        left = right = np.zeros(len(targets), np.int64)
    pick = np.where(
        np.abs(sorted_stamps[left] - targets) <= np.abs(sorted_stamps[right] - targets), left, right
    )
    found = order[pick]
    return np.where(np.abs(stamps[found] - targets) <= max_difference, found, -1)


def pose_matrix(row: list[str]) -> np.ndarray:
    """A 4x4 camera-to-world pose from TUM's ``tx ty tz qx qy qz qw``."""
    values = [float(v) for v in row]
    return pose_from_quaternion(values[:3], values[3:7])  # scalar-last, as TUM writes


def records(root: Path, options: TumOptions) -> list[ImageRecord]:
    """The chosen colour frames with their depth image and pose (where the sequence has poses:
    frames without a pose close enough in time are left out)."""
    root = require_folder(root)
    rgb_stamps, rgb_rows = read_stamped(root / "rgb.txt", 1)
    if not rgb_rows:
        raise DatasetError(f"{root}/rgb.txt lists no frames")
    depth_stamps, depth_rows = (
        read_stamped(root / "depth.txt", 1) if (root / "depth.txt").is_file() else (np.zeros(0), [])
    )
    has_poses = (root / "groundtruth.txt").is_file()
    pose_stamps, pose_rows = (
        read_stamped(root / "groundtruth.txt", 7) if has_poses else (np.zeros(0), [])
    )
    depth_of = nearest(depth_stamps, rgb_stamps, options.max_difference)
    pose_of = nearest(pose_stamps, rgb_stamps, options.max_difference)
    usable = np.flatnonzero(pose_of >= 0) if has_poses else np.arange(len(rgb_rows))
    if len(usable) == 0:
        raise DatasetError(f"{root}: no colour frame has a pose within {options.max_difference} s")
    chosen = usable[options.offset : options.until : options.stride]
    fx = fy = options.focal if options.focal is not None else None
    K = np.array(
        [[fx or options.fx, 0, options.cx], [0, fy or options.fy, options.cy], [0, 0, 1]],
        np.float64,
    )
    found = []
    for index, k in enumerate(chosen.tolist()):
        colour = root / rgb_rows[k][0]
        if not colour.is_file():
            raise DatasetError(f"rgb.txt names {rgb_rows[k][0]}, which is not in {root}")
        depth = root / depth_rows[depth_of[k]][0] if depth_of[k] >= 0 else None
        found.append(
            ImageRecord(
                name=rgb_rows[k][0],
                path=colour,
                place="",
                sequence_index=index,
                pose=pose_matrix(pose_rows[pose_of[k]]) if has_poses else None,
                intrinsics=K,
                depth_path=depth if depth is not None and depth.is_file() else None,
                depth_scale=options.depth_scale,
            )
        )
    return found


class TumReader:
    """TUM RGB-D frames; places come from the poses (the ``poses`` place policy), and a
    sequence without ``groundtruth.txt`` (or with ``ignore_poses``) is registered."""

    name = "tum"
    options = TumOptions()

    def read(self, root: Path, options: TumOptions) -> Dataset:
        """The chosen frames (see :func:`records`)."""
        found = records(root, options)
        if options.ignore_poses:
            found = [dataclasses.replace(r, pose=None, truth_pose=r.pose) for r in found]
        if any(r.pose is None for r in found) and any(r.depth_path is None for r in found):
            raise DatasetError("frames without poses need a depth image each (depth.txt)")
        return Dataset(Path(root), self.name, found, [], [], place_policy="poses")

    def queries(self, root: Path, options: TumOptions, truth: Path | None) -> list[Query]:
        """The chosen frames with their true poses (their true places come from the map)."""
        return [Query(r.name, r.path, pose=r.pose) for r in records(root, options)]
