"""The ``7scenes`` layout: RGB-D frames (``frame-NNNNNN.color.jpg``, ``.depth.png``,
``.pose.txt``) and ``camera-intrinsics.txt``, as in Microsoft's 7-Scenes."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from visloc.config import bounded
from visloc.errors import DatasetError, OptionError
from visloc.io.layouts.base import Dataset, ImageRecord, Query, read_matrix, require_folder


@dataclass(frozen=True)
class SevenScenesOptions:
    """Which frames of a 7-Scenes sequence are read, and with which camera."""

    stride: int = bounded(1, 1, 1_000_000)
    offset: int = bounded(0, 0, 1_000_000_000)
    #: Stop before this frame (None: the end), e.g. a map from one part of the trajectory.
    until: int | None = None
    #: Override fx = fy of camera-intrinsics.txt for the colour camera (pixels); see
    #: `visloc eval focal`.
    focal: float | None = None
    #: Set the recorded poses aside: the build registers the scans instead.
    ignore_poses: bool = False


def frames(root: Path, options: SevenScenesOptions) -> list[Path]:
    """Colour frames, every ``stride``-th from ``offset`` until before ``until``."""
    root = require_folder(root)
    frames_dir = root / "frames" if (root / "frames").is_dir() else root
    found = sorted(frames_dir.glob("frame-*.color.*"))
    if not found:
        raise DatasetError(f"{root} has no 7-Scenes frames (frame-NNNNNN.color.jpg)")
    if options.stride < 1 or options.offset < 0:
        raise DatasetError("--stride must be at least 1 and --offset at least 0")
    if options.until is not None and options.until <= options.offset:
        raise DatasetError(f"--until ({options.until}) must be after --offset ({options.offset})")
    return found[options.offset : options.until : options.stride]


def depth_path(colour: Path) -> Path:
    """The depth image beside a colour frame (frame-N.color.jpg -> frame-N.depth.png)."""
    return colour.with_name(f"{colour.name.split('.')[0]}.depth.png")


def records(root: Path, options: SevenScenesOptions) -> list[ImageRecord]:
    """Image records (pose, intrinsics, depth path) of the chosen frames, without places."""
    root = require_folder(root)
    # 7-Scenes ships the depth camera's K; the colour camera is taken to share it unless
    # the focal option gives its own focal length.
    depth_intrinsics = read_matrix(root / "camera-intrinsics.txt", (3, 3))
    intrinsics = depth_intrinsics
    if options.focal is not None:
        if not options.focal > 0:
            raise OptionError(f"--focal must be positive, got {options.focal}")
        intrinsics = intrinsics.copy()
        intrinsics[0, 0] = intrinsics[1, 1] = options.focal
    found = []
    for index, colour in enumerate(frames(root, options)):
        stem = colour.name.split(".")[0]
        pose = read_matrix(colour.with_name(f"{stem}.pose.txt"), (4, 4))
        depth = depth_path(colour)
        found.append(
            ImageRecord(
                name=str(colour.relative_to(root)),
                path=colour,
                place="",
                sequence_index=index,
                pose=pose,
                intrinsics=intrinsics,
                depth_path=depth if depth.is_file() else None,
                depth_intrinsics=depth_intrinsics,
            )
        )
    return found


class SevenScenesReader:
    """Posed RGB-D frames; places come from the poses (the ``poses`` place policy)."""

    name = "7scenes"
    options = SevenScenesOptions()

    def read(self, root: Path, options: SevenScenesOptions) -> Dataset:
        """The chosen frames. With ``ignore_poses`` the recorded poses are set aside (kept as
        ``truth_pose``) and the build registers the scans."""
        found = records(root, options)
        if options.ignore_poses:
            if any(r.depth_path is None for r in found):
                raise DatasetError("--ignore-poses needs a depth image beside every colour frame")
            found = [dataclasses.replace(r, pose=None, truth_pose=r.pose) for r in found]
        return Dataset(Path(root), self.name, found, [], [], place_policy="poses")

    def queries(self, root: Path, options: SevenScenesOptions, truth: Path | None) -> list[Query]:
        """The chosen frames with their true poses (their true places come from the map)."""
        return [Query(r.name, r.path, pose=r.pose) for r in records(root, options)]
