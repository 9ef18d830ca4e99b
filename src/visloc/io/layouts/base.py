"""What a dataset reader returns: image records to build from, places, and queries with truth."""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from visloc.errors import DatasetError, NotFoundError
from visloc.io.images import IMAGE_SUFFIXES


def pose_from_quaternion(translation: Any, quaternion_xyzw: Any) -> np.ndarray:
    """A 4x4 camera-to-world pose from a translation and a quaternion (x, y, z, w; normalised
    here); ValueError for a zero or non-finite quaternion."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(quaternion_xyzw, np.float64)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm == 0:
        raise ValueError("the quaternion is zero")
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(q / norm).as_matrix()
    pose[:3, 3] = np.asarray(translation, np.float64)
    return pose


@dataclass(frozen=True)
class ImageRecord:
    """One image of a dataset and what is known about it before feature extraction."""

    name: str  # path relative to the dataset root
    path: Path
    place: str  # "" until a place policy assigns one
    sequence_index: int
    pose: np.ndarray | None = None  # 4x4 camera-to-world
    intrinsics: np.ndarray | None = None  # 3x3 K
    depth_path: Path | None = None
    #: The depth camera's K when it differs from the colour camera's (``intrinsics``).
    depth_intrinsics: np.ndarray | None = None
    #: Depth image units per metre (7-Scenes: 1000, TUM: 5000).
    depth_scale: float = 1000.0
    #: The recorded pose when the build was asked to ignore it (kept only to score the
    #: registration against).
    truth_pose: np.ndarray | None = None
    #: (N, 5) pixel x, y and world X, Y, Z of points this image observes in a reconstruction
    #: (a COLMAP model): the image's keypoints take their 3-D points from these.
    model_points: np.ndarray | None = None


#: The note of a map whose images come without a camera (a video without --focal).
NO_CAMERA = (
    "no camera intrinsics: give --focal or --camera for a camera with the map (--sfm estimates one)"
)


@dataclass(frozen=True)
class PlaceSpec:
    """A place (node) of a dataset."""

    name: str
    description: str = ""
    attributes: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Dataset:
    """Images, the places the layout defines (maybe none yet), and edges between places.

    ``place_policy`` names how the build derives places the layout does not give: "poses"
    (k-means over camera poses), "sequence" (consecutive groups) or "" (the layout's own).
    """

    root: Path
    layout: str
    images: list[ImageRecord]
    places: list[PlaceSpec]
    edges: list[tuple[str, str, float]]
    place_policy: str = ""
    #: What the reader wants the user to know about the map it gives (a missing camera).
    notes: list[str] = field(default_factory=list)

    @property
    def needs_registration(self) -> bool:
        """Every image has depth and none has a pose: the scans must be registered."""
        return bool(self.images) and all(
            r.depth_path is not None and r.pose is None for r in self.images
        )


@dataclass(frozen=True)
class Query:
    """A query image and its ground truth: acceptable map images, or a true place and pose."""

    name: str
    path: Path
    truth_images: frozenset[str] = frozenset()
    truth_place: str | None = None
    pose: np.ndarray | None = None
    #: The recording's own time of the frame (a bag message's stamp, seconds), where known.
    timestamp: float | None = None


class DatasetReader(Protocol):
    """One layout: its name, its options, the records to build from and its queries."""

    name: str
    #: The layout's options (a frozen dataclass instance with the defaults).
    options: Any

    def read(self, root: Path, options: Any) -> Dataset:
        """The dataset to build a map from."""

    def queries(self, root: Path, options: Any, truth: Path | None) -> list[Query]:
        """Query images with their ground truth."""


def natural_key(name: str) -> list[int | str]:
    """Sort key that orders embedded numbers by value: 2.jpg before 10.jpg."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def image_files(folder: Path) -> list[Path]:
    """Image files directly in ``folder``, in natural name order (capture order)."""
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=lambda p: natural_key(p.name))


def require_folder(root: Path) -> Path:
    """The folder, or a NotFoundError naming it."""
    root = Path(root)
    if not root.is_dir():
        raise NotFoundError(f"no dataset folder at {root}")
    return root


def frames_folder(source: Path, chosen: str | None) -> Path:
    """The folder a recording's (a bag's, a video's) frames are written to: ``chosen``, else
    ``<source>.frames`` beside it; created, or an error naming the option that moves it."""
    folder = Path(chosen) if chosen else source.parent / f"{source.name}.frames"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DatasetError(
            f"cannot write the frames of {source.name} to {folder} ({exc.strerror}); "
            "choose a folder with --set layout.frames=DIR"
        ) from None
    return folder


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


def queries_from_truth_csv(folder: Path, truth_file: Path) -> list[Query]:
    """Queries listed in a ``query,matching_refs`` CSV, found in ``folder``."""
    truth = read_truth_csv(truth_file)
    files = {p.name: p for p in image_files(folder)} if Path(folder).is_dir() else {}
    if not files:
        raise DatasetError(f"{folder} holds no query images")
    missing = sorted(set(truth) - set(files))
    if missing:
        raise DatasetError(
            f"{len(missing)} queries in {truth_file} are not in {folder}: "
            f"{', '.join(missing[:3])}..."
        )
    return [Query(name, files[name], frozenset(refs)) for name, refs in truth.items()]
