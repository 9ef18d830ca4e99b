"""The ``folders`` layout: one sub-folder per place, named after the place."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from visloc.errors import DatasetError
from visloc.io.layouts.base import (
    Dataset,
    ImageRecord,
    PlaceSpec,
    Query,
    image_files,
    queries_from_truth_csv,
    require_folder,
)


@dataclass(frozen=True)
class FoldersOptions:
    """The folders layout has no options: the folder tree says everything."""


def place_folders(root: Path) -> list[tuple[Path, list[Path]]]:
    """(folder, its images) of each place sub-folder, in name order."""
    root = require_folder(root)
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        hint = " (it holds images: try --layout sequence)" if image_files(root) else ""
        raise DatasetError(f"{root} has no place sub-folders{hint}")
    found = []
    for folder in folders:
        files = image_files(folder)
        if not files:
            raise DatasetError(f"place folder {folder} holds no images")
        found.append((folder, files))
    return found


class FoldersReader:
    """A folder per place; its images are the place's views (queries: truth = the folder)."""

    name = "folders"
    options = FoldersOptions()

    def read(self, root: Path, options: FoldersOptions) -> Dataset:
        """Places and images from the folder tree."""
        images: list[ImageRecord] = []
        places: list[PlaceSpec] = []
        for folder, files in place_folders(root):
            places.append(PlaceSpec(folder.name))
            start = len(images)
            images.extend(
                ImageRecord(str(f.relative_to(root)), f, folder.name, start + i)
                for i, f in enumerate(files)
            )
        return Dataset(Path(root), self.name, images, places, [])

    def queries(self, root: Path, options: FoldersOptions, truth: Path | None) -> list[Query]:
        """Every image of every sub-folder; its true place is the folder's name (or, with a
        truth CSV, the map images the CSV lists)."""
        if truth is not None:
            return [
                q
                for folder, _ in place_folders(root)
                for q in queries_from_truth_csv(folder, truth)
            ]
        return [
            Query(str(f.relative_to(root)), f, truth_place=folder.name)
            for folder, files in place_folders(root)
            for f in files
        ]
