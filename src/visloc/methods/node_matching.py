"""Node matching (the thesis' SIFT method, and visloc's default built from the same stages).

The query is matched against every image of every place: forward (query -> image) and reverse
(image -> query) ratio-test matches give each image a score; each place's worker returns its
best image; the best place wins, or the answer is "uncertain" below a threshold.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from visloc.config import MethodConfig
from visloc.engine import default_workers
from visloc.engine.executor import single_threaded_blas
from visloc.errors import IncompatibleMapError
from visloc.features.sift import descriptors_for_matching
from visloc.mapping.build import EXTRACTOR, FeatureSettings
from visloc.matching.nn import (
    KdTreeIndex,
    MatchCounts,
    match_counts,
    tree_if_needed,
    use_brute_force,
)
from visloc.matching.scores import image_scores
from visloc.methods.base import FeatureLocalizer, elapsed_ms
from visloc.store import MapData
from visloc.types import Camera, Candidate, Features, Localization


@dataclass
class _MapImage:
    id: int
    name: str
    place: str
    descriptors: np.ndarray  # float32, as matched
    pose: np.ndarray | None
    tree: KdTreeIndex | None = None


@dataclass(frozen=True)
class _PlaceResult:
    image_ids: np.ndarray
    counts: list[MatchCounts]


class NodeMatchingLocalizer(FeatureLocalizer):
    """Match the query against all map images, one pool worker per place."""

    def __init__(self, config: MethodConfig) -> None:
        super().__init__(config)
        self._places: dict[str, list[_MapImage]] = {}
        self._images: dict[int, _MapImage] = {}
        self._pool: ThreadPoolExecutor | None = None
        self._workers = 1

    def prepare(self, map_data: MapData) -> None:
        """Hold every image's matching descriptors in memory, grouped by place."""
        settings = FeatureSettings.from_dict(map_data.info.feature_options)
        if settings.extractor != EXTRACTOR:
            raise IncompatibleMapError(
                f"map {map_data.info.name!r} holds {settings.extractor!r} features; "
                f"method {self.config.name!r} matches {EXTRACTOR!r} features"
            )
        self.use_map_settings(map_data)
        use_root = self.config.matching.rootsift
        self._places = {p.name: [] for p in map_data.places}
        self._images = {}
        for image in map_data.images:
            entry = _MapImage(
                id=image.id,
                name=image.name,
                place=map_data.place_name(image.place_id),
                descriptors=descriptors_for_matching(
                    map_data.features[image.id].descriptors, use_root
                ),
                pose=image.pose,
            )
            self._places[entry.place].append(entry)
            self._images[image.id] = entry
        self._places = {name: imgs for name, imgs in self._places.items() if imgs}
        workers = self.config.decision.workers or default_workers()
        self.close()
        self._workers = max(1, min(workers, len(self._places)))
        self._pool = ThreadPoolExecutor(max_workers=self._workers, thread_name_prefix="place")

    def close(self) -> None:
        """Stop the place workers."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Extract the query's features with the map's settings, then :meth:`locate_features`."""
        features, timings = self.extract(rgb)
        result = self.locate_features(features)
        result.timings = {**timings, **result.timings}
        return result

    def locate_features(self, features: Features) -> Localization:
        """Localize a query from its features."""
        if self._pool is None:
            raise RuntimeError("prepare() the localizer with a map first")
        too_few = self.too_few_features(features, {})
        if too_few is not None:
            return too_few
        decision = self.config.decision
        started = time.perf_counter()
        query = descriptors_for_matching(features.descriptors, self.config.matching.rootsift)
        query_tree = None
        if not all(
            use_brute_force(len(query), len(i.descriptors), self.config.matching)
            for i in self._images.values()
        ):
            query_tree = KdTreeIndex(query, self.config.matching)
        with single_threaded_blas(self._workers > 1):
            per_place = list(
                self._pool.map(
                    lambda imgs: self._match_place(query, query_tree, imgs),
                    self._places.values(),
                )
            )
        matching_ms = elapsed_ms(started)
        decided = time.perf_counter()
        image_ids = np.concatenate([r.image_ids for r in per_place])
        counts = [c for r in per_place for c in r.counts]
        forward = np.array([c.forward for c in counts])
        reverse = np.array([c.reverse for c in counts])
        mutual = np.array([c.mutual for c in counts])
        scores = image_scores(forward, reverse, mutual, decision.score)
        order = np.argsort(-scores, kind="stable")[: decision.top_k]
        candidates = [
            Candidate(
                score=float(scores[k]),
                image_id=int(image_ids[k]),
                image=self._images[int(image_ids[k])].name,
                place=self._images[int(image_ids[k])].place,
                forward=int(forward[k]),
                reverse=int(reverse[k]),
            )
            for k in order
        ]
        best = candidates[0]
        return self.answer(
            features,
            candidates,
            pose=self._images[best.image_id].pose,
            uncertain_reason=(
                f"best score {best.score:g} is below {decision.uncertain_below:g}: try again"
            ),
            timings={"matching_ms": matching_ms, "decision_ms": elapsed_ms(decided)},
        )

    def _match_place(
        self, query: np.ndarray, query_tree: KdTreeIndex | None, images: list[_MapImage]
    ) -> _PlaceResult:
        options = self.config.matching
        counts = []
        for image in images:
            image.tree = tree_if_needed(image.tree, image.descriptors, len(query), options)
            counts.append(match_counts(query, image.descriptors, options, query_tree, image.tree))
        return _PlaceResult(np.array([i.id for i in images], dtype=np.int64), counts)
