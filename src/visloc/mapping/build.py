"""build_map: extract features of a dataset's images and store them as a map, atomically."""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from visloc.config import ImageOptions, SiftOptions
from visloc.engine import Executor
from visloc.errors import DatasetError, ImageError, IncompatibleMapError
from visloc.features import extract_features
from visloc.geometry.rgbd import back_project, colour_to_depth_pixels, sample_depth, to_world
from visloc.io.datasets import Dataset, ImageRecord
from visloc.io.images import decode_image, load_depth, read_image_bytes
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
    extra: Any = None


class MapMethodBuilder(Protocol):
    """What a method adds to a map build: a per-image stage, new Places, artefacts."""

    method: str

    def per_image(self, rgb: np.ndarray) -> Any:
        """Computed beside the features of each image (e.g. a colour signature)."""

    def regroup(self, dataset: Dataset, extras: list[Any]) -> Dataset:
        """The dataset with the method's own Places (images in the same order), or as it was."""

    def artefacts(
        self,
        image_ids: list[int],
        places: list[str],
        descriptors: list[np.ndarray],
        extras: list[Any],
        progress: ProgressCallback | None = None,
    ) -> list[tuple[str, dict[str, Any], dict[str, np.ndarray]]]:
        """(name, options, arrays) of each artefact to store with the map."""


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
    method: str | None = None
    artefacts: int = 0
    registration: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return dataclasses.asdict(self)


def extract_image(
    record: ImageRecord,
    settings: FeatureSettings,
    skip_bad_images: bool = False,
    per_image: Callable[[np.ndarray], Any] | None = None,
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
    if record.depth_path is not None and record.intrinsics is not None:
        # Without a pose (scans still to register) the points stay in the camera frame.
        pose = record.pose if record.pose is not None else np.eye(4)
        features = with_world_points(
            features,
            rgb,
            load_depth(record.depth_path),
            record.intrinsics,
            pose,
            depth_K=record.depth_intrinsics,
        )
    extra = per_image(rgb) if per_image is not None else None
    return ExtractedImage(record, features, width, height, digest, extra=extra)


def with_world_points(
    features: Features,
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    camera_to_world: np.ndarray,
    depth_K: np.ndarray | None = None,
) -> Features:
    """The features with each keypoint's world point (NaN where depth is invalid) and colour.

    Depth is looked up (median of a 3x3 window) where the keypoint's colour ray meets the depth
    image — through ``depth_K`` when the depth camera has its own, else at the same relative
    position — and back-projected with the colour camera's K.
    """
    pixels = features.keypoints[:, :2].astype(np.float64)
    if depth_K is not None:
        at = colour_to_depth_pixels(pixels, K, depth_K)
    else:
        at = pixels * np.array([depth.shape[1] / rgb.shape[1], depth.shape[0] / rgb.shape[0]])
    metres = sample_depth(depth, at)
    points = to_world(back_project(pixels, metres, K), camera_to_world).astype(np.float32)
    at = np.clip(np.rint(pixels).astype(np.int64), 0, [rgb.shape[1] - 1, rgb.shape[0] - 1])
    colours = rgb[at[:, 1], at[:, 0]].astype(np.uint8)
    return dataclasses.replace(features, points3d=points, colours=colours)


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
    builder: MapMethodBuilder | None = None,
    artefact_progress: ProgressCallback | None = None,
) -> BuildSummary:
    """Extract features of every image on the executor, then write the map in one transaction.

    Nothing is written unless the whole build succeeds. Images with fewer than
    ``settings.sift.min_features`` features are skipped and listed; unreadable images stop the
    build unless ``skip_bad_images``. A method's ``builder`` may compute a per-image extra,
    replace the dataset's Places and add artefacts (vocabularies, signatures...).
    """
    settings = settings or FeatureSettings()
    if not dataset.images:
        raise DatasetError(f"{dataset.root} has no images to build a map from")
    store.check_new_map(name, replace=replace)
    started = time.perf_counter()
    per_image = builder.per_image if builder is not None else None
    extracted: list[ExtractedImage] = []
    results = executor.map(
        lambda r: extract_image(r, settings, skip_bad_images, per_image), dataset.images
    )
    for done, result in enumerate(results, start=1):
        extracted.append(result)
        if progress is not None:
            progress(done, len(dataset.images))
    kept = [e for e in extracted if e.features is not None]
    skipped = [
        {"image": e.record.name, "reason": e.skipped or ""} for e in extracted if e.features is None
    ]
    if not kept:
        raise DatasetError(
            f"no image of {dataset.root} has {settings.sift.min_features} or more features; "
            "nothing to build"
        )
    registration: dict[str, Any] | None = None
    if dataset.register_poses:
        from visloc.mapping.registration import register_dataset

        dataset, kept, registration = register_dataset(dataset, kept)
    if builder is not None:
        dataset = builder.regroup(
            dataclasses.replace(dataset, images=[e.record for e in kept]),
            [e.extra for e in kept],
        )
        kept = [dataclasses.replace(e, record=r) for e, r in zip(kept, dataset.images, strict=True)]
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
        image_ids = [
            writer.add_image(
                place_id=place_ids[e.record.place],
                name=e.record.name,
                path=str(e.record.path),
                content_hash=e.content_hash,
                sequence_index=e.record.sequence_index,
                width=e.width,
                height=e.height,
                extractor=settings.extractor,
                features=e.features,
                pose=e.record.pose,
                intrinsics=e.record.intrinsics,
            )
            for e in kept
            if e.features is not None
        ]
        artefact_names: list[str] = []
        if builder is not None:
            for artefact, options, arrays in builder.artefacts(
                image_ids,
                [e.record.place for e in kept],
                [e.features.descriptors for e in kept if e.features is not None],
                [e.extra for e in kept],
                artefact_progress,
            ):
                writer.add_artefact(builder.method, artefact, options, arrays)
                artefact_names.append(artefact)
        used = {e.record.place for e in kept}
        summary = BuildSummary(
            map_name=name,
            places=len(dataset.places),
            images=len(kept),
            features=sum(len(e.features) for e in kept if e.features is not None),
            edges=len(dataset.edges),
            skipped=skipped,
            empty_places=[p.name for p in dataset.places if p.name not in used],
            seconds=round(time.perf_counter() - started, 3),
            method=builder.method if builder is not None else None,
            artefacts=len(artefact_names),
            registration=registration,
        )
        writer.set_summary(summary.to_dict())
    return summary
