"""Dataset layouts: one reader per layout, the same names for building and for queries.

Adding a layout is one module here with a reader class (``name``, ``options``, ``read``,
``queries``) and one line in :data:`READERS`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from visloc.errors import OptionError
from visloc.io.layouts.base import (
    Dataset,
    DatasetReader,
    ImageRecord,
    PlaceSpec,
    Query,
    image_files,
    natural_key,
    read_matrix,
    read_truth_csv,
)
from visloc.io.layouts.colmap import ColmapReader
from visloc.io.layouts.csv_index import CsvReader
from visloc.io.layouts.folders import FoldersReader
from visloc.io.layouts.rosbag import RosbagReader
from visloc.io.layouts.sequence import SequenceReader
from visloc.io.layouts.sevenscenes import SevenScenesReader
from visloc.io.layouts.tum import TumReader
from visloc.io.layouts.video import VideoReader

READERS: dict[str, DatasetReader] = {
    reader.name: reader
    for reader in (
        FoldersReader(),
        SequenceReader(),
        SevenScenesReader(),
        CsvReader(),
        TumReader(),
        RosbagReader(),
        ColmapReader(),
        VideoReader(),
    )
}

#: Older names kept working: ``eval --layout folder`` was a flat folder with a truth CSV.
ALIASES = {"folder": "sequence"}


def get_reader(layout: str) -> DatasetReader:
    """The reader of a layout (or of an older alias)."""
    name = ALIASES.get(layout, layout)
    if name not in READERS:
        raise OptionError(f"unknown layout {layout!r}; choose one of {', '.join(READERS)}")
    return READERS[name]


def read_dataset(layout: str, root: Path, options: Any | None = None) -> Dataset:
    """Read a dataset in a layout (its default options unless given)."""
    reader = get_reader(layout)
    return reader.read(Path(root), reader.options if options is None else options)


__all__ = [
    "READERS",
    "Dataset",
    "DatasetReader",
    "ImageRecord",
    "PlaceSpec",
    "Query",
    "get_reader",
    "image_files",
    "natural_key",
    "read_dataset",
    "read_matrix",
    "read_truth_csv",
]
