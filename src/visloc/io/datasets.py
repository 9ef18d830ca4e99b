"""Dataset readers: a folder per place, a flat image sequence, or the 7-Scenes RGB-D layout."""

from __future__ import annotations

import csv
import dataclasses
import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from visloc.errors import DatasetError, NotFoundError
from visloc.geometry.places import cluster_poses, trajectory_edges
from visloc.io.images import IMAGE_SUFFIXES

Layout = Literal["folders", "sequence", "7scenes"]
LAYOUTS: tuple[Layout, ...] = ("folders", "sequence", "7scenes")


@dataclass(frozen=True)
class ImageRecord:
    """One image of a dataset and what is known about it before feature extraction."""

    name: str  # path relative to the dataset root
    path: Path
    place: str
    sequence_index: int
    pose: np.ndarray | None = None  # 4x4 camera-to-world
    intrinsics: np.ndarray | None = None  # 3x3 K
    depth_path: Path | None = None
    #: The depth camera's K when it differs from the colour camera's (``intrinsics``).
    depth_intrinsics: np.ndarray | None = None
    #: The recorded pose when the build was asked to ignore it (kept only to score the
    #: registration against).
    truth_pose: np.ndarray | None = None


@dataclass(frozen=True)
class PlaceSpec:
    """A place (node) of a dataset."""

    name: str
    description: str = ""
    attributes: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Dataset:
    """Images grouped into places, and edges between places."""

    root: Path
    layout: Layout
    images: list[ImageRecord]
    places: list[PlaceSpec]
    edges: list[tuple[str, str, float]]
    #: Poses must be estimated by registering the scans (7-Scenes with --ignore-poses); places
    #: are then derived from the estimated poses with ``place_options``.
    register_poses: bool = False
    place_options: SevenScenesOptions | None = None


@dataclass(frozen=True)
class SevenScenesOptions:
    """How frames of a 7-Scenes sequence are picked and grouped into places."""

    stride: int = 1
    offset: int = 0
    n_places: int = 10
    #: Metres a unit of viewing direction counts as when clustering poses into places.
    heading_weight: float = 1.0
    #: Estimate the poses by registering the scans instead of reading them.
    ignore_poses: bool = False
    #: Override fx = fy of camera-intrinsics.txt (pixels); see `visloc eval focal`.
    focal: float | None = None
    #: Stop before this frame (None: the end), e.g. a map from one part of the trajectory.
    until: int | None = None


def natural_key(name: str) -> list[int | str]:
    """Sort key that orders embedded numbers by value: 2.jpg before 10.jpg."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def image_files(folder: Path) -> list[Path]:
    """Image files directly in ``folder``, in natural name order (capture order)."""
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=lambda p: natural_key(p.name))


def _require_folder(root: Path) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise NotFoundError(f"no dataset folder at {root}")
    return root


def read_folders(root: Path) -> Dataset:
    """One sub-folder per place, named after the place; its images are the place's views."""
    root = _require_folder(root)
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        hint = " (it holds images: try --layout sequence)" if image_files(root) else ""
        raise DatasetError(f"{root} has no place sub-folders{hint}")
    images: list[ImageRecord] = []
    places: list[PlaceSpec] = []
    for folder in folders:
        files = image_files(folder)
        if not files:
            raise DatasetError(f"place folder {folder} holds no images")
        places.append(PlaceSpec(folder.name))
        start = len(images)
        images.extend(
            ImageRecord(str(f.relative_to(root)), f, folder.name, start + i)
            for i, f in enumerate(files)
        )
    return Dataset(root, "folders", images, places, [])


def read_sequence(root: Path, group: int = 1) -> Dataset:
    """Images of a flat folder in capture (name) order; every ``group`` of them form a place.

    A place is named after its first image's stem (its only one when ``group`` is 1);
    consecutive places are joined by an edge.
    """
    if group < 1:
        raise DatasetError(f"--group must be at least 1, got {group}")
    root = _require_folder(root)
    files = image_files(root)
    if not files:
        raise DatasetError(f"{root} holds no images")
    places = [PlaceSpec(files[start].stem) for start in range(0, len(files), group)]
    images = [ImageRecord(f.name, f, places[i // group].name, i) for i, f in enumerate(files)]
    edges = [(a.name, b.name, 1.0) for a, b in itertools.pairwise(places)]
    return Dataset(root, "sequence", images, places, edges)


def read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated matrix file with a clear error for a missing or malformed one."""
    if not path.is_file():
        raise NotFoundError(f"missing {path}")
    try:
        matrix = np.loadtxt(path, dtype=np.float64)
    except ValueError as exc:
        raise DatasetError(f"{path} is not a numeric matrix: {exc}") from exc
    if matrix.shape != shape or not np.all(np.isfinite(matrix)):
        raise DatasetError(f"{path} should hold a finite {shape[0]}x{shape[1]} matrix")
    return matrix


def seven_scenes_frames(root: Path, options: SevenScenesOptions) -> list[Path]:
    """Colour frames of a 7-Scenes folder, every ``stride``-th from ``offset`` until before
    ``until``."""
    root = _require_folder(root)
    frames_dir = root / "frames" if (root / "frames").is_dir() else root
    frames = sorted(frames_dir.glob("frame-*.color.*"))
    if not frames:
        raise DatasetError(f"{root} has no 7-Scenes frames (frame-NNNNNN.color.jpg)")
    if options.stride < 1 or options.offset < 0:
        raise DatasetError("--stride must be at least 1 and --offset at least 0")
    if options.until is not None and options.until <= options.offset:
        raise DatasetError(f"--until ({options.until}) must be after --offset ({options.offset})")
    return frames[options.offset : options.until : options.stride]


def seven_scenes_depth_path(colour: Path) -> Path:
    """The depth image beside a 7-Scenes colour frame (frame-N.color.jpg -> frame-N.depth.png)."""
    return colour.with_name(f"{colour.name.split('.')[0]}.depth.png")


def seven_scenes_records(root: Path, options: SevenScenesOptions) -> list[ImageRecord]:
    """Image records (with pose, intrinsics and depth path) of the chosen 7-Scenes frames.

    Places are not assigned yet (``place`` is empty); see :func:`read_7scenes`.
    """
    root = _require_folder(root)
    # 7-Scenes ships the depth camera's K; the colour camera is taken to share it unless
    # --focal gives its own focal length.
    depth_intrinsics = read_matrix(root / "camera-intrinsics.txt", (3, 3))
    intrinsics = depth_intrinsics
    if options.focal is not None:
        if options.focal <= 0:
            raise DatasetError(f"--focal must be positive, got {options.focal}")
        intrinsics = intrinsics.copy()
        intrinsics[0, 0] = intrinsics[1, 1] = options.focal
    records = []
    for index, colour in enumerate(seven_scenes_frames(root, options)):
        stem = colour.name.split(".")[0]
        pose = read_matrix(colour.with_name(f"{stem}.pose.txt"), (4, 4))
        depth = seven_scenes_depth_path(colour)
        records.append(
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
    return records


def read_7scenes(root: Path, options: SevenScenesOptions | None = None) -> Dataset:
    """A 7-Scenes sequence, places derived by clustering camera positions and headings.

    With ``ignore_poses`` the recorded poses are set aside (kept as ``truth_pose``) and the
    dataset asks the build to register the scans and derive the places afterwards.
    """
    options = options or SevenScenesOptions()
    root = _require_folder(root)
    records = seven_scenes_records(root, options)
    if options.ignore_poses:
        if any(r.depth_path is None for r in records):
            raise DatasetError("--ignore-poses needs a depth image beside every colour frame")
        records = [dataclasses.replace(r, pose=None, truth_pose=r.pose) for r in records]
        return Dataset(root, "7scenes", records, [], [], register_poses=True, place_options=options)
    return places_from_poses(Dataset(root, "7scenes", records, [], []), options)


def places_from_poses(dataset: Dataset, options: SevenScenesOptions) -> Dataset:
    """The dataset with places from k-means over its images' poses, and trajectory edges."""
    poses = np.stack([r.pose for r in dataset.images])
    labels, centres = cluster_poses(poses, options.n_places, options.heading_weight)
    names = [f"place-{i:02d}" for i in range(len(centres))]
    places = [
        PlaceSpec(
            name,
            description=f"pose cluster {i} of {len(centres)}",
            attributes={
                "centre": [float(v) for v in centres[i]],
                "heading_weight": options.heading_weight,
            },
        )
        for i, name in enumerate(names)
    ]
    images = [
        dataclasses.replace(r, place=names[label])
        for r, label in zip(dataset.images, labels, strict=True)
    ]
    edges = [(names[a], names[b], float(n)) for a, b, n in trajectory_edges(labels)]
    return dataclasses.replace(
        dataset, images=images, places=places, edges=edges, register_poses=False
    )


def read_dataset(
    root: Path,
    layout: Layout,
    *,
    group: int = 1,
    seven_scenes: SevenScenesOptions | None = None,
) -> Dataset:
    """Read a dataset folder in the given layout."""
    if layout == "folders":
        return read_folders(root)
    if layout == "sequence":
        return read_sequence(root, group)
    if layout == "7scenes":
        return read_7scenes(root, seven_scenes)
    raise DatasetError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")


def read_truth_csv(path: Path) -> dict[str, set[str]]:
    """A ground-truth CSV ``query,matching_refs`` (refs space-separated) as {query: {refs}}."""
    if not path.is_file():
        raise NotFoundError(f"no ground-truth file at {path}")
    truth: dict[str, set[str]] = {}
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or len(header) < 2:
            raise DatasetError(f"{path}: expected a header 'query,matching_refs'")
        for line_number, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) < 2:
                raise DatasetError(f"{path}:{line_number}: expected two columns")
            truth[row[0].strip()] = set(row[1].split())
    if not truth:
        raise DatasetError(f"{path} lists no queries")
    return truth
