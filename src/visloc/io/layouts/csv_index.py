"""The ``csv`` layout: any labelled collection as a map, from one CSV file.

Columns: ``image`` (a path relative to the CSV), the place (``place``, or the column
``place_column`` names, e.g. ``floor``), an optional ``split`` (rows in ``map_splits`` go into
the map, rows in ``query_splits`` are queries with their place as truth; without the column
every row is a map image) and optional pose columns ``tx,ty,tz,qw,qx,qy,qz`` (metres, the
camera-to-world rotation as a unit quaternion). Rows keep their order (the capture order).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from visloc.errors import DatasetError, NotFoundError
from visloc.io.layouts.base import Dataset, ImageRecord, PlaceSpec, Query, pose_from_quaternion

POSE_COLUMNS = ("tx", "ty", "tz", "qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class CsvOptions:
    """Where the CSV is and which columns mean what."""

    #: The CSV file ("": the dataset argument itself, or ``metadata.csv`` inside it).
    index: str = ""
    image_column: str = "image"
    place_column: str = "place"
    split_column: str = "split"
    #: Comma-separated split values of map images and of queries.
    map_splits: str = "gallery,map,train,db"
    query_splits: str = "query,test"


def quaternion_pose(values: list[float]) -> np.ndarray:
    """A 4x4 camera-to-world pose from (tx, ty, tz, qw, qx, qy, qz)."""
    w, x, y, z = values[3:7]
    return pose_from_quaternion(values[:3], [x, y, z, w])


@dataclass(frozen=True)
class _Row:
    image: str
    path: Path
    place: str
    split: str
    pose: np.ndarray | None


class CsvReader:
    """Map images and queries listed in a CSV file."""

    name = "csv"
    options = CsvOptions()

    def _csv(self, root: Path, options: CsvOptions) -> Path:
        root = Path(root)
        path = Path(options.index) if options.index else root
        if options.index and not path.exists() and (root / options.index).exists():
            path = root / options.index  # named relative to the dataset folder
        if path.is_dir():
            path = path / "metadata.csv"
        if not path.is_file():
            raise NotFoundError(f"no CSV index at {path} (give it with --index FILE)")
        return path

    def _rows(self, root: Path, options: CsvOptions) -> list[_Row]:
        path = self._csv(root, options)
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            header = reader.fieldnames or []
            for needed in (options.image_column, options.place_column):
                if needed not in header:
                    raise DatasetError(
                        f"{path} has no column {needed!r} (columns: {', '.join(header)}); "
                        "choose one with --place-column or --set layout.image_column=..."
                    )
            with_pose = all(c in header for c in POSE_COLUMNS)
            rows = []
            for line, row in enumerate(reader, start=2):
                pose = None
                if with_pose:
                    try:
                        pose = quaternion_pose([float(row[c]) for c in POSE_COLUMNS])
                    except (TypeError, ValueError) as exc:
                        raise DatasetError(f"{path}:{line}: bad pose ({exc})") from exc
                image = (row.get(options.image_column) or "").strip()
                place = (row.get(options.place_column) or "").strip()
                if not image or not place:
                    raise DatasetError(f"{path}:{line}: empty image or place")
                rows.append(
                    _Row(
                        image,
                        path.parent / image,
                        place,
                        (row.get(options.split_column) or "").strip().lower(),
                        pose,
                    )
                )
        if not rows:
            raise DatasetError(f"{path} lists no images")
        missing = [r.image for r in rows if not r.path.is_file()]
        if missing:
            raise DatasetError(
                f"{len(missing)} images listed in {path} are missing: {', '.join(missing[:3])}"
            )
        return rows

    @staticmethod
    def _splits(text: str) -> set[str]:
        return {s.strip().lower() for s in text.split(",") if s.strip()}

    def read(self, root: Path, options: CsvOptions) -> Dataset:
        """The map rows: rows in ``map_splits`` (every row where no row has a split)."""
        rows = self._rows(root, options)
        wanted = self._splits(options.map_splits)
        if any(r.split for r in rows):
            rows = [r for r in rows if r.split in wanted]
        if not rows:
            raise DatasetError(f"no row of the CSV is in a map split ({options.map_splits})")
        names = list(dict.fromkeys(r.place for r in rows))
        images = [ImageRecord(r.image, r.path, r.place, k, pose=r.pose) for k, r in enumerate(rows)]
        csv_path = self._csv(root, options)
        return Dataset(csv_path.parent, self.name, images, [PlaceSpec(n) for n in names], [])

    def queries(self, root: Path, options: CsvOptions, truth: Path | None) -> list[Query]:
        """The query rows, their place as the truth."""
        wanted = self._splits(options.query_splits)
        rows = [r for r in self._rows(root, options) if r.split in wanted]
        if not rows:
            raise DatasetError(f"no row of the CSV is in a query split ({options.query_splits})")
        return [Query(r.image, r.path, truth_place=r.place, pose=r.pose) for r in rows]
