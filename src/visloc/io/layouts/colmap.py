"""The ``colmap`` layout: a COLMAP sparse model (text or binary) and the images it was made
from, as a posed 3-D map (each keypoint takes the 3-D point COLMAP triangulated at it)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from visloc.errors import DatasetError
from visloc.io.colmap import read_model
from visloc.io.layouts.base import Dataset, ImageRecord, Query, require_folder


@dataclass(frozen=True)
class ColmapOptions:
    """Where the model and its images are, relative to the dataset folder."""

    #: The model folder (default: sparse/0, else sparse, else the folder itself).
    model: str = ""
    #: The images folder (default: images, else the folder itself).
    images: str = ""


def model_folder(root: Path, options: ColmapOptions) -> Path:
    """The model folder a dataset folder and its options name."""
    if options.model:
        return root / options.model
    for candidate in (root / "sparse" / "0", root / "sparse", root):
        if (candidate / "images.bin").is_file() or (candidate / "images.txt").is_file():
            return candidate
    raise DatasetError(f"{root} holds no COLMAP model (sparse/0/images.bin or images.txt)")


def records(root: Path, options: ColmapOptions) -> list[ImageRecord]:
    """The model's registered images with their poses, K and observed 3-D points."""
    root = require_folder(root)
    images = (
        root / options.images
        if options.images
        else (root / "images" if (root / "images").is_dir() else root)
    )
    found = []
    for index, image in enumerate(read_model(model_folder(root, options))):
        path = images / image.name
        if not path.is_file():
            raise DatasetError(f"the model names {image.name}, which is not in {images}")
        found.append(
            ImageRecord(
                name=image.name,
                path=path,
                place="",
                sequence_index=index,
                pose=image.camera_to_world,
                intrinsics=image.K,
                model_points=image.observations,
            )
        )
    return found


class ColmapReader:
    """A COLMAP reconstruction; places come from its poses."""

    name = "colmap"
    options = ColmapOptions()

    def read(self, root: Path, options: ColmapOptions) -> Dataset:
        """The registered images (see :func:`records`)."""
        return Dataset(
            Path(root), self.name, records(Path(root), options), [], [], place_policy="poses"
        )

    def queries(self, root: Path, options: ColmapOptions, truth: Path | None) -> list[Query]:
        """The registered images with their model poses as truth."""
        return [Query(r.name, r.path, pose=r.pose) for r in records(Path(root), options)]
