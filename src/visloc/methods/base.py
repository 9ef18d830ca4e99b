"""What every method is made of: the Localizer protocol, the build-time Indexer protocol and
its typed Artefact, and the steps the localizers share."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, Self, TypeVar, runtime_checkable

import numpy as np

from visloc.config import bounded
from visloc.engine.executor import LocalExecutor
from visloc.engine.heap import retain_freed_memory
from visloc.engine.threads import single_thread_blas
from visloc.errors import IncompatibleMapError, OptionError
from visloc.features import extract_features
from visloc.features.options import EXTRACTOR, FeatureSettings
from visloc.features.registry import LocalFeature, local_feature
from visloc.io.layouts import Dataset
from visloc.matching.places import matchable_unit
from visloc.matching.verify import verified_inliers
from visloc.store import MapData
from visloc.types import Camera, CameraPose, Candidate, Features, Localization, View

ProgressCallback = Callable[[int, int], None]


#: A method's (or an index's) options: a frozen dataclass of sections.
OptionsT = TypeVar("OptionsT")


class Localizer(Protocol[OptionsT]):
    """Prepare once from a map, then answer queries."""

    name: str
    options: OptionsT

    def prepare(self, map_data: MapData) -> None:
        """Load what queries need from the map (indexes, descriptor arrays...)."""

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Where was this RGB image taken?"""

    def close(self) -> None:
        """Release worker pools."""


class Artefact(Protocol):
    """A method's stored index: arrays and the options that made them (never pickled)."""

    #: The options that made it, as plain JSON types.
    options: dict[str, Any]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays to store, by name."""

    @classmethod
    def from_arrays(cls, options: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """The artefact stored by :meth:`to_arrays`."""


@dataclass(frozen=True)
class IndexImage:
    """A map image as an indexer sees it."""

    id: int
    name: str
    path: str
    place: str


@dataclass
class IndexInput:
    """What an indexer builds from: the map's images (in map order) with their places, their
    features, and any per-image extras the build computed beside them."""

    map_name: str
    images: list[IndexImage]
    features: Callable[[int], Features]
    settings: FeatureSettings
    #: image id -> {extra name: value}, from :meth:`Indexer.per_image` stages at build time.
    extras: dict[int, dict[str, Any]] = field(default_factory=dict)

    def extra(
        self,
        name: str,
        compute: Callable[[IndexImage], Any],
        progress: ProgressCallback | None = None,
    ) -> list[Any]:
        """One extra per image: as the build computed it, else computed now (from the file),
        on a thread per CPU — decoding and the pixel stages release the GIL."""
        missing = [i for i in self.images if name not in self.extras.get(i.id, {})]
        computed: dict[int, Any] = {}
        if missing:
            with LocalExecutor() as executor:
                for done, (image, value) in enumerate(
                    zip(missing, executor.map(compute, missing), strict=True), start=1
                ):
                    computed[image.id] = value
                    if progress is not None:
                        progress(done, len(missing))
        return [
            computed[i.id] if i.id in computed else self.extras[i.id][name] for i in self.images
        ]


class Indexer(Protocol[OptionsT]):
    """The build-time stage of a method: a stored map in, the method's artefact out."""

    #: The artefact's name space in the store (several methods may share one artefact).
    key: str
    #: The index options (a frozen dataclass instance with the defaults).
    options: OptionsT
    #: The artefact's type.
    artefact: ClassVar[type]

    def per_image(self, options: OptionsT) -> dict[str, Callable[[np.ndarray], Any]]:
        """Stages run on each image's pixels during a build (none: {})."""

    def places(
        self, dataset: Dataset, extras: list[dict[str, Any]], options: OptionsT
    ) -> Dataset | None:
        """The method's own places for a new map (None: the build's place policy decides)."""

    def build(
        self, source: IndexInput, options: OptionsT, progress: ProgressCallback | None
    ) -> Any:
        """The artefact of a map."""


@runtime_checkable
class IncrementalIndexer(Indexer[OptionsT], Protocol[OptionsT]):
    """An indexer whose artefact follows images being added and removed, untrained (what
    ``map add`` and ``map remove`` keep up to date; others' artefacts are dropped)."""

    def update(self, artefact: Any, added: IndexInput | None, removed: list[int]) -> Any:
        """The artefact with images added (their features in ``added``) and removed."""


ARTEFACT_NAME = "index"

A = TypeVar("A")


def stored_artefact(map_data: MapData, key: str, kind: type[A], method: str) -> A:
    """The typed artefact stored under ``key``, or an error saying how to make it."""
    found = map_data.artefacts.get((key, ARTEFACT_NAME))
    if found is None:
        raise IncompatibleMapError(
            f"map {map_data.info.name!r} has no {key} index: run 'visloc map index --map "
            f"{map_data.info.name} --method {method}' (or build with --method {method})"
        )
    options, arrays = found
    try:
        return kind.from_arrays(options, arrays)  # type: ignore[attr-defined]
    except (KeyError, TypeError, ValueError) as exc:
        raise IncompatibleMapError(
            f"map {map_data.info.name!r} holds a {key} index this visloc cannot read ({exc}): "
            f"run 'visloc map index --map {map_data.info.name} --method {method} --replace'"
        ) from exc


def elapsed_ms(started: float) -> float:
    """Milliseconds since ``started`` (a perf_counter reading), rounded to microseconds."""
    return round((time.perf_counter() - started) * 1000.0, 3)


def view_of(candidate: Candidate, pose: np.ndarray | None) -> View:
    """The answer's view: a candidate and its map image's stored pose."""
    return View(
        candidate.image_id,
        candidate.image,
        candidate.place,
        candidate.score,
        None if pose is None else np.asarray(pose).tolist(),
        None if pose is None else [float(v) for v in pose[:3, 3]],
    )


@dataclass(frozen=True)
class StructureGuardOptions:
    """The product's floor behind a seed method's own rule (its ``guard`` section): a
    confident answer needs its view to share geometry with the image beyond chance — at least
    ``min_inliers`` mutual matches that agree with one two-view model, the floor the default's
    decision was calibrated to against distractor images (docs/results.md §8). An image with no
    structure (noise, another building) is then ``not_found`` whatever the method scored.
    ``enabled=false`` gives the papers' rules alone."""

    enabled: bool = True
    min_inliers: int = bounded(12, 0, 100_000)
    ratio_squared: float = bounded(0.64, 0.0, 1.0)
    threshold_px: float = bounded(3.0, 0.1, 100.0)
    #: The query's strongest features matched (ASIFT queries have up to 40,000).
    query_features: int = bounded(4000, 2, 100_000)


def check_extractor(
    method: str, extractors: tuple[str, ...], extractor: str, map_name: str | None = None
) -> None:
    """Refuse (IncompatibleMapError) a method on features it does not work with."""
    if extractor in extractors:
        return
    holds = f"map {map_name!r} holds" if map_name else "the build extracts"
    raise IncompatibleMapError(
        f"{holds} {extractor!r} features; method {method!r} works with "
        f"{' or '.join(repr(e) for e in extractors)} features only"
    )


class FeatureLocalizer:
    """Shared steps of the localizers: query features with the map's settings, the
    too-few-features answer, and the answer from ranked candidates (behind the structure
    guard where ``options`` has a ``guard`` section).

    ``options`` must have a ``decision`` section with ``uncertain_below`` and ``top_k``.
    """

    #: The local features (names of :mod:`visloc.features.registry`) the method works with.
    extractors: ClassVar[tuple[str, ...]] = (EXTRACTOR,)
    #: Whether its ``executor`` section may name a Ray cluster (``executor.kind = "ray"``).
    runs_on_cluster: ClassVar[bool] = False

    def __init__(self, name: str, options: Any) -> None:
        self.name = name
        self.options = options
        self._settings: FeatureSettings | None = None
        self._feature: LocalFeature | None = None
        self._map: MapData | None = None

    @property
    def settings(self) -> FeatureSettings:
        """The map's feature settings, which queries are extracted with."""
        if self._settings is None:
            raise RuntimeError("prepare() the localizer with a map first")
        return self._settings

    @property
    def map_data(self) -> MapData:
        """The map the localizer was prepared with."""
        if self._map is None:
            raise RuntimeError("prepare() the localizer with a map first")
        return self._map

    @property
    def feature(self) -> LocalFeature:
        """The map's local feature (its extraction and its unit rows)."""
        if self._feature is None:
            raise RuntimeError("prepare() the localizer with a map first")
        return self._feature

    def use_map_settings(self, map_data: MapData) -> None:
        """Adopt the feature settings the map was built with (and the map, whose views the
        structure guard checks answers against). Refuses a map of features the method does
        not work with, and a cluster for a method that runs on local threads only."""
        executor = getattr(self.options, "executor", None)
        if executor is not None and executor.kind != "local" and not self.runs_on_cluster:
            raise OptionError(f"method {self.name!r} runs on local threads only, not on a cluster")
        settings = FeatureSettings.from_dict(map_data.info.feature_options)
        check_extractor(self.name, self.extractors, settings.extractor, map_data.info.name)
        self._settings = settings
        self._feature = local_feature(settings.extractor)
        self._map = map_data

    def close(self) -> None:
        """Release resources (none by default)."""

    def extract(self, rgb: np.ndarray) -> tuple[Features, dict[str, float]]:
        """The query's features and the time they took."""
        # In the process that answers queries (see visloc.engine.threads and .heap): no
        # spinning BLAS workers, and the scale space of the last SIFT pass kept for the next.
        single_thread_blas()
        retain_freed_memory()
        started = time.perf_counter()
        features = extract_features(rgb, self.settings)
        return features, {"features_ms": elapsed_ms(started)}

    def too_few_features(
        self, features: Features, timings: dict[str, float]
    ) -> Localization | None:
        """The ``insufficient_features`` answer, or None when there are enough features."""
        minimum = self.settings.min_features
        if len(features) >= minimum:
            return None
        return Localization(
            status="insufficient_features",
            method=self.name,
            n_features=len(features),
            reason=f"{len(features)} features, fewer than {minimum}: turn and try again",
            timings=timings,
        )

    def answer(
        self,
        features: Features,
        candidates: list[Candidate],
        *,
        view_pose: np.ndarray | None,
        uncertain_reason: str,
        timings: dict[str, float],
        score: float | None = None,
        place: str | None = None,
        camera_pose: CameraPose | None = None,
        alternatives: list[CameraPose] | None = None,
        details: dict[str, Any] | None = None,
    ) -> Localization:
        """The answer from ranked candidates: the best one, 'uncertain' below the threshold.

        ``score`` and ``place`` default to the best candidate's; ``view_pose`` is the returned
        view's stored pose (where the map says that image was taken from).
        """
        best = candidates[0]
        score = best.score if score is None else score
        confident = score >= self.options.decision.uncertain_below
        if confident:
            unsupported = self._without_structure(features, best)
            if unsupported is not None:
                return Localization(
                    status="not_found",
                    method=self.name,
                    n_features=len(features),
                    score=float(score),
                    candidates=candidates,
                    reason=unsupported,
                    timings=timings,
                    details=details or {},
                )
        return Localization(
            status="localized" if confident else "uncertain",
            method=self.name,
            n_features=len(features),
            place=best.place if place is None else place,
            score=float(score),
            view=view_of(best, view_pose),
            camera_pose=camera_pose,
            alternatives=alternatives or [],
            candidates=candidates,
            reason=None if confident else uncertain_reason,
            timings=timings,
            details=details or {},
        )

    def _without_structure(self, features: Features, best: Candidate) -> str | None:
        """Why the best candidate fails the structure guard, or None when it passes (or the
        method has no guard)."""
        guard: StructureGuardOptions | None = getattr(self.options, "guard", None)
        if guard is None or not guard.enabled or self._map is None:
            return None
        stored = self._map.features_of([best.image_id])[best.image_id]
        query = features.subset(guard.query_features)
        inliers = verified_inliers(
            query.keypoints,
            matchable_unit(query.descriptors, self.feature.unit_rows),
            stored.keypoints,
            matchable_unit(stored.descriptors, self.feature.unit_rows),
            ratio_squared=guard.ratio_squared,
            threshold_px=guard.threshold_px,
        )
        if inliers >= guard.min_inliers:
            return None
        return (
            f"the best view shares {inliers} verified matches with the image, fewer than "
            f"chance allows ({guard.min_inliers}): nothing in this map agrees with it"
        )
