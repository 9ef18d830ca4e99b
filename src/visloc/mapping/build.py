"""build_map: a dataset in, a stored map out, in one transaction. It orchestrates the steps:

extract (features, depth points, per-image stages of the indexes) on the executor → register
the scans when they have depth but no poses → move 3-D points into the world → places (a
method's own, else the place policy) → write places, edges, images and features → run each
requested method's indexer on the written map, in the same transaction.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from visloc.engine import Executor
from visloc.errors import DatasetError
from visloc.features.options import EXTRACTOR, FeatureSettings, OrbOptions, SiftOptions
from visloc.features.registry import local_feature
from visloc.io.images import ImageOptions
from visloc.io.layouts import Dataset
from visloc.mapping.extract import ExtractedImage, extract_image, in_world
from visloc.mapping.overlap import OverlapOptions, index_edges, wants_edges
from visloc.mapping.places import PlaceOptions, assign_places, labelled_places
from visloc.mapping.register import RegistrationOptions, register_images
from visloc.mapping.sfm import SfmOptions, reconstruct
from visloc.methods.base import check_extractor
from visloc.methods.indexing import ARTEFACT_NAME, Indexer, IndexImage, IndexInput
from visloc.methods.placevote.index import RetrievalIndex
from visloc.methods.registry import DEFAULT_METHOD, get_method
from visloc.store import MapStore
from visloc.store.writer import MapWriter
from visloc.types import Features

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class ExtractorChoice:
    """Which local feature the map holds (a name of :mod:`visloc.features.registry`)."""

    extractor: str = EXTRACTOR


@dataclass(frozen=True)
class BuildOptions:
    """Everything a build decides: features, places, registration (``--set section.field``)."""

    features: ExtractorChoice = field(default_factory=ExtractorChoice)
    image: ImageOptions = field(default_factory=ImageOptions)
    sift: SiftOptions = field(default_factory=SiftOptions)
    orb: OrbOptions = field(default_factory=OrbOptions)
    places: PlaceOptions = field(default_factory=PlaceOptions)
    registration: RegistrationOptions = field(default_factory=RegistrationOptions)
    sfm: SfmOptions = field(default_factory=SfmOptions)
    overlap: OverlapOptions = field(default_factory=OverlapOptions)

    @property
    def feature_settings(self) -> FeatureSettings:
        """The feature settings stored on the map (the extractor checked: OptionError)."""
        local_feature(self.features.extractor)
        return FeatureSettings(
            image=self.image, sift=self.sift, extractor=self.features.extractor, orb=self.orb
        )


@dataclass(frozen=True)
class IndexRequest:
    """A method index to build: the indexer and its options."""

    indexer: Indexer[Any]
    options: Any
    method: str = ""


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
    steps: list[str] = field(default_factory=list)
    #: What structure from motion registered (``--sfm`` builds).
    sfm: dict[str, Any] | None = None
    #: How the edges were found: the layout's or place policy's, by visual overlap, by the
    #: order of capture (and how many image pairs were verified for the overlap).
    edges_by: dict[str, int] = field(default_factory=dict)
    #: What the layout's reader said about the map (a video without a camera, say).
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return dataclasses.asdict(self)


def extract_dataset(
    dataset: Dataset,
    settings: FeatureSettings,
    executor: Executor,
    skip_bad_images: bool = False,
    per_image: dict[str, Callable[[Any], Any]] | None = None,
    progress: ProgressCallback | None = None,
) -> tuple[list[ExtractedImage], list[dict[str, str]]]:
    """Every image's features on the executor: the kept images, and the skipped ones with
    their reasons (an error when no image is usable)."""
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
            f"no image of {dataset.root} has {settings.min_features} or more features; "
            "nothing to build"
        )
    return kept, skipped


def write_images(
    writer: MapWriter,
    kept: list[ExtractedImage],
    place_ids: dict[str, int],
    settings: FeatureSettings,
    first_index: int = 0,
) -> list[int]:
    """Insert the images and their features; their ids, in order."""
    return [
        writer.add_image(
            place_id=place_ids[e.record.place],
            name=e.record.name,
            path=str(e.record.path),
            content_hash=e.content_hash,
            sequence_index=first_index + e.record.sequence_index,
            width=e.width,
            height=e.height,
            extractor=settings.extractor,
            features=e.features,  # type: ignore[arg-type]  # kept images have features
            pose=e.record.pose,
            intrinsics=e.record.intrinsics,
        )
        for e in kept
    ]


def index_input_of(
    name: str, image_ids: list[int], kept: list[ExtractedImage], settings: FeatureSettings
) -> IndexInput:
    """What an indexer builds from, for images just extracted."""
    features: dict[int, Features] = {
        i: e.features for i, e in zip(image_ids, kept, strict=True) if e.features is not None
    }
    return IndexInput(
        map_name=name,
        images=[
            IndexImage(i, e.record.name, str(e.record.path), e.record.place)
            for i, e in zip(image_ids, kept, strict=True)
        ],
        features=features.__getitem__,
        settings=settings,
        extras={i: e.extras for i, e in zip(image_ids, kept, strict=True)},
    )


def default_indexes() -> list[IndexRequest]:
    """The default method's index with its default options (every map has one)."""
    indexer = get_method(DEFAULT_METHOD).indexer
    return [] if indexer is None else [IndexRequest(indexer, indexer.options, DEFAULT_METHOD)]


def build_map(
    dataset: Dataset,
    store: MapStore,
    executor: Executor,
    *,
    name: str,
    options: BuildOptions | None = None,
    replace: bool = False,
    skip_bad_images: bool = False,
    progress: ProgressCallback | None = None,
    indexes: list[IndexRequest] | None = None,
    index_progress: ProgressCallback | None = None,
) -> BuildSummary:
    """Extract features of every image on the executor, then write the map in one transaction.

    Nothing is written unless the whole build succeeds. Images with fewer than the chosen
    extractor's ``min_features`` features are skipped and listed; unreadable images stop the
    build unless ``skip_bad_images``. ``indexes`` None builds the default method's index;
    ``[]`` builds none.
    """
    options = options or BuildOptions()
    settings = options.feature_settings
    indexes = default_indexes() if indexes is None else indexes
    for request in indexes:
        if request.method:
            check_extractor(
                request.method, get_method(request.method).extractors, settings.extractor
            )
    if not dataset.images:
        raise DatasetError(f"{dataset.root} has no images to build a map from")
    store.check_new_map(name, replace=replace)
    started = time.perf_counter()
    per_image = {
        stage: fn
        for request in indexes
        for stage, fn in request.indexer.per_image(request.options).items()
    }
    steps = []
    sfm: dict[str, Any] | None = None
    if options.sfm.enabled:
        steps.append("sfm")
        dataset, sfm = reconstruct(dataset, options.sfm)
    steps.append("extract")
    kept, skipped = extract_dataset(
        dataset, settings, executor, skip_bad_images, per_image, progress
    )
    if dataset.needs_registration:
        steps.append("register")
    kept, registration = _in_world(dataset, kept, options)
    steps.append("places")
    dataset, kept = _placed(
        dataclasses.replace(dataset, images=[e.record for e in kept]), kept, indexes, options
    )
    with store.write_map(
        name,
        layout=dataset.layout,
        source=str(dataset.root),
        feature_options=settings.to_dict(),
        replace=replace,
    ) as writer:
        steps.append("write")
        n_features, edges_by = _write(
            writer, name, dataset, kept, options, indexes, steps, index_progress
        )
        used = {e.record.place for e in kept}
        summary = BuildSummary(
            map_name=name,
            places=len(dataset.places),
            images=len(kept),
            features=n_features,
            edges=sum(v for k, v in edges_by.items() if k != "pairs_verified"),
            skipped=skipped,
            empty_places=[p.name for p in dataset.places if p.name not in used],
            seconds=round(time.perf_counter() - started, 3),
            method=", ".join(r.method for r in indexes) or None,
            artefacts=len(indexes),
            registration=registration,
            steps=steps,
            sfm=sfm,
            edges_by=edges_by,
            notes=list(dataset.notes),
        )
        writer.set_summary(summary.to_dict())
    return summary


def _in_world(
    dataset: Dataset, kept: list[ExtractedImage], options: BuildOptions
) -> tuple[list[ExtractedImage], dict[str, Any] | None]:
    """The kept images with their world poses (recorded, or registered where the dataset
    has none) and their points moved into the world; the registration's report."""
    registration: dict[str, Any] | None = None
    poses: list[np.ndarray | None]
    if dataset.needs_registration:
        registered, registration = register_images(
            [e.features for e in kept],  # type: ignore[misc]  # kept images have features
            [e.record.truth_pose for e in kept],
            options.registration,
        )
        poses = list(registered)
    else:
        poses = [e.record.pose for e in kept]
    return [in_world(e, pose) for e, pose in zip(kept, poses, strict=True)], registration


def _placed(
    dataset: Dataset,
    kept: list[ExtractedImage],
    indexes: list[IndexRequest],
    options: BuildOptions,
) -> tuple[Dataset, list[ExtractedImage]]:
    """The dataset and its images in places: a method's own (the first index that proposes
    them), else the build's place policy."""
    proposed = [r.indexer.places(dataset, [e.extras for e in kept], r.options) for r in indexes]
    own = [d for d in proposed if d is not None]
    if own:
        dataset = labelled_places(dataset, own[0].labels, own[0].names, own[0].places)
    else:
        dataset = assign_places(dataset, options.places)
    kept = [dataclasses.replace(e, record=r) for e, r in zip(kept, dataset.images, strict=True)]
    return dataset, kept


def _write(
    writer: MapWriter,
    name: str,
    dataset: Dataset,
    kept: list[ExtractedImage],
    options: BuildOptions,
    indexes: list[IndexRequest],
    steps: list[str],
    index_progress: ProgressCallback | None,
) -> tuple[int, dict[str, int]]:
    """Places, edges, images and features, then each index's artefact, then the edges found
    by overlap and capture order, into the open transaction; how many features were written
    and how the edges were found."""
    settings = options.feature_settings
    place_ids = {
        p.name: writer.add_place(p.name, p.description, p.attributes) for p in dataset.places
    }
    for start, end, weight in dataset.edges:
        writer.add_edge(place_ids[start], place_ids[end], weight)
    image_ids = write_images(writer, kept, place_ids, settings)
    source = index_input_of(name, image_ids, kept, settings)
    features = {i.id: source.features(i.id) for i in source.images}
    retrieval = None
    for request in indexes:
        steps.append(f"index:{request.indexer.key}")
        artefact = request.indexer.build(source, request.options, index_progress)
        writer.add_artefact(
            request.indexer.key, ARTEFACT_NAME, artefact.options, artefact.to_arrays()
        )
        retrieval = artefact if isinstance(artefact, RetrievalIndex) else retrieval
    edges_by = {"layout": len(dataset.edges)}
    if retrieval is not None and wants_edges(options.overlap, bool(dataset.edges)):
        steps.append("overlap")
        number = {place: k for k, place in enumerate(place_ids)}
        found = index_edges(retrieval.inverted, source, list(place_ids), options.overlap)
        ids = list(place_ids.values())
        given = {tuple(sorted((number[a], number[b]))) for a, b, _ in dataset.edges}
        added = [(a, b, w) for a, b, w in found.edges if (a, b) not in given]
        for a, b, weight in added:
            writer.add_edge(ids[a], ids[b], weight)
        edges_by |= found.counts(added)
    return sum(len(f) for f in features.values()), edges_by
