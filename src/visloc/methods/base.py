"""What every localizer is made of: the Localizer protocol (and the Observer a tracker needs),
and the steps the localizers share (query features with the map's settings, stage timings,
the structure guard, the answer from ranked candidates). The build-time side is
:mod:`visloc.methods.indexing`."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, TypeVar, runtime_checkable

import numpy as np

from visloc.config import bounded
from visloc.engine.heap import retain_freed_memory
from visloc.engine.threads import single_thread_blas
from visloc.errors import IncompatibleMapError, OptionError
from visloc.features import extract_features
from visloc.features.options import EXTRACTOR, FeatureSettings
from visloc.features.registry import LocalFeature, local_feature
from visloc.matching.places import matchable_unit
from visloc.matching.verify import verified_inliers
from visloc.store import MapData
from visloc.types import (
    Camera,
    CameraPose,
    Candidate,
    Features,
    FrameEvidence,
    Localization,
    View,
)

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


@runtime_checkable
class Observer(Protocol):
    """A localizer whose answers come with the per-image evidence a tracker weighs (the
    default's): ``within``, a tracker's expected map images, most likely first."""

    @property
    def gives_poses(self) -> bool:
        """Whether a localized answer of this map has a metric pose (the map has 3-D and
        poses are on)."""
        ...

    def observe(
        self,
        rgb: np.ndarray,
        camera: Camera | None = None,
        within: np.ndarray | None = None,
        predicted: np.ndarray | None = None,
    ) -> tuple[Localization, FrameEvidence | None]:
        """The answer and its evidence (None: too few features to search); ``predicted``,
        where the tracker has one, the frame's expected camera-to-world pose."""
        ...


def elapsed_ms(started: float) -> float:
    """Milliseconds since ``started`` (a perf_counter reading), rounded to microseconds."""
    return round((time.perf_counter() - started) * 1000.0, 3)


class StageClock:
    """Times the stages of one query into its timings: ``with stage("pose"): ...`` records
    ``pose_ms``, so stages are timed around, not from inside."""

    def __init__(self, timings: dict[str, float]) -> None:
        self.timings = timings

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        started = time.perf_counter()
        yield
        self.timings[f"{stage}_ms"] = elapsed_ms(started)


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
        # One decision: an uncertain answer names no place, view or pose (its best match
        # is its first candidate).
        return Localization(
            status="localized" if confident else "uncertain",
            method=self.name,
            n_features=len(features),
            place=(best.place if place is None else place) if confident else None,
            score=float(score),
            view=view_of(best, view_pose) if confident else None,
            camera_pose=camera_pose if confident else None,
            alternatives=(alternatives or []) if confident else [],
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
