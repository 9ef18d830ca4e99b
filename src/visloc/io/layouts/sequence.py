"""The ``sequence`` layout: a flat folder of images in capture (natural name) order."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from visloc.errors import DatasetError, OptionError
from visloc.io.layouts.base import (
    Dataset,
    ImageRecord,
    Query,
    image_files,
    queries_from_truth_csv,
    require_folder,
)


@dataclass(frozen=True)
class SequenceOptions:
    """The sequence layout has no options of its own; places come from the build's place
    policy (``--group N`` consecutive images per place)."""


class SequenceReader:
    """Images of a flat folder in name order; queries listed in a truth CSV."""

    name = "sequence"
    options = SequenceOptions()

    def read(self, root: Path, options: SequenceOptions) -> Dataset:
        """The images, in order, without places yet (the ``sequence`` place policy groups
        them)."""
        root = require_folder(root)
        files = image_files(root)
        if not files:
            raise DatasetError(f"{root} holds no images")
        images = [ImageRecord(f.name, f, "", i) for i, f in enumerate(files)]
        return Dataset(root, self.name, images, [], [], place_policy="sequence")

    def queries(self, root: Path, options: SequenceOptions, truth: Path | None) -> list[Query]:
        """The queries a ``query,matching_refs`` CSV lists, found in the folder."""
        root = require_folder(Path(root))  # a missing folder is named before a missing flag
        if truth is None:
            raise OptionError("--truth FILE is needed with --layout sequence (or folder)")
        return queries_from_truth_csv(root, truth)
