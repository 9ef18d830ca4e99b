"""build_map: extract features of a dataset's images and store them as a map, atomically."""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from visloc.config import ImageOptions, SiftOptions
from visloc.engine import Executor
from visloc.errors import DatasetError, ImageError, IncompatibleMapError
from visloc.features import extract_features
from visloc.io.datasets import Dataset, ImageRecord
from visloc.io.images import decode_image, read_image_bytes
from visloc.store import MapStore
from visloc.types import Features

EXTRACTOR = "sift"

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class FeatureSettings:
    """Everything that decides what features a map holds; stored on the map and checked."""

    image: ImageOptions = field(default_factory=ImageOptions)
    sift: SiftOptions = field(default_factory=SiftOptions)
    extractor: str = EXTRACTOR

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeatureSettings:
        """The settings stored by :meth:`to_dict`; unknown ones mean another visloc built it."""
        try:
            return cls(
                image=ImageOptions(**data["image"]),
                sift=SiftOptions(**data["sift"]),
                extractor=data.get("extractor", EXTRACTOR),
            )
        except (KeyError, TypeError) as exc:
            raise IncompatibleMapError(
                f"the map's feature settings are not ones this visloc knows ({exc}): "
                "rebuild the map with this version"
            ) from exc


@dataclass(frozen=True)
class ExtractedImage:
    """One image after feature extraction (or the reason it was skipped)."""

    record: ImageRecord
    features: Features | None
    width: int = 0
    height: int = 0
    content_hash: str = ""
    skipped: str | None = None


@dataclass
class BuildSummary:
    """What a build did."""

    map_name: str
    places: int
    images: int
    features: int
    edges: int
    skipped: list[dict[str, str]]
    empty_places: list[str]
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return dataclasses.asdict(self)


def extract_image(
    record: ImageRecord, settings: FeatureSettings, skip_bad_images: bool = False
) -> ExtractedImage:
    """Read, decode and describe one image; too few features marks it skipped."""
    data = read_image_bytes(record.path)
    try:
        rgb = decode_image(data, name=record.name, max_pixels=settings.image.max_pixels)
    except ImageError as exc:
        if not skip_bad_images:
            raise
        return ExtractedImage(record, None, skipped=str(exc))
    features = extract_features(rgb, settings.image, settings.sift)
    digest = hashlib.sha256(data).hexdigest()
    height, width = rgb.shape[:2]
    if len(features) < settings.sift.min_features:
        reason = f"{len(features)} features < {settings.sift.min_features}"
        return ExtractedImage(record, None, width, height, digest, skipped=reason)
    return ExtractedImage(record, features, width, height, digest)


def build_map(
    dataset: Dataset,
    store: MapStore,
    executor: Executor,
    *,
    name: str,
    settings: FeatureSettings | None = None,
    replace: bool = False,
    skip_bad_images: bool = False,
    progress: ProgressCallback | None = None,
) -> BuildSummary:
    """Extract features of every image on the executor and write the map in one transaction.

    Nothing is written unless the whole build succeeds. Images with fewer than
    ``settings.sift.min_features`` features are skipped and listed; unreadable images stop the
    build unless ``skip_bad_images``.
    """
    settings = settings or FeatureSettings()
    if not dataset.images:
        raise DatasetError(f"{dataset.root} has no images to build a map from")
    started = time.perf_counter()
    total = len(dataset.images)
    skipped: list[dict[str, str]] = []
    n_images = n_features = 0
    images_per_place = dict.fromkeys((p.name for p in dataset.places), 0)
    with store.write_map(
        name,
        layout=dataset.layout,
        source=str(dataset.root),
        feature_options=settings.to_dict(),
        replace=replace,
    ) as writer:
        place_ids = {
            p.name: writer.add_place(p.name, p.description, p.attributes) for p in dataset.places
        }
        for source, target, weight in dataset.edges:
            writer.add_edge(place_ids[source], place_ids[target], weight)
        results = executor.map(
            lambda r: extract_image(r, settings, skip_bad_images), dataset.images
        )
        for done, result in enumerate(results, start=1):
            if result.features is None:
                skipped.append({"image": result.record.name, "reason": result.skipped or ""})
            else:
                writer.add_image(
                    place_id=place_ids[result.record.place],
                    name=result.record.name,
                    path=str(result.record.path),
                    content_hash=result.content_hash,
                    sequence_index=result.record.sequence_index,
                    width=result.width,
                    height=result.height,
                    extractor=settings.extractor,
                    features=result.features,
                    pose=result.record.pose,
                    intrinsics=result.record.intrinsics,
                )
                n_images += 1
                n_features += len(result.features)
                images_per_place[result.record.place] += 1
            if progress is not None:
                progress(done, total)
        if n_images == 0:
            raise DatasetError(
                f"no image of {dataset.root} has {settings.sift.min_features} or more features; "
                "nothing to build"
            )
        summary = BuildSummary(
            map_name=name,
            places=len(dataset.places),
            images=n_images,
            features=n_features,
            edges=len(dataset.edges),
            skipped=skipped,
            empty_places=[p for p, n in images_per_place.items() if n == 0],
            seconds=round(time.perf_counter() - started, 3),
        )
        writer.set_summary(summary.to_dict())
    return summary
