"""Node matching: the thesis' SIFT method, and visloc's exhaustive RootSIFT baseline.

The query is matched against every image of every place: forward (query -> image) and reverse
(image -> query) ratio-test matches give each image a score; each place's worker returns its
best image; the best place wins, or the answer is "uncertain" below a threshold. This scans the
whole map by design (the thesis' method): its cost grows linearly with the map.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from visloc.config import bounded
from visloc.engine import default_workers
from visloc.engine.executor import ExecutorOptions, single_threaded_libraries
from visloc.features.sift import descriptors_for_matching
from visloc.matching.nn import (
    KdTreeIndex,
    MatchCounts,
    match_counts,
    tree_if_needed,
    use_brute_force,
)
from visloc.matching.options import MatchOptions
from visloc.matching.scores import ScoreName, image_scores
from visloc.methods.base import FeatureLocalizer, StructureGuardOptions, elapsed_ms
from visloc.methods.registry import MethodSpec
from visloc.store import MapData
from visloc.types import Camera, Candidate, Features, Localization


@dataclass(frozen=True)
class NodeDecisionOptions:
    """How image scores become an answer."""

    #: "2min" = 2·min(forward, reverse) (the thesis), "sum", "max", or "mutual" (mutual matches).
    score: ScoreName = "2min"
    #: Below this best score the answer is "uncertain".
    uncertain_below: float = bounded(20.0, 0.0, 1e9)
    top_k: int = bounded(5, 1, 1000)


@dataclass(frozen=True)
class NodeMatchingOptions:
    """Options of node matching."""

    matching: MatchOptions = field(default_factory=MatchOptions)
    decision: NodeDecisionOptions = field(default_factory=NodeDecisionOptions)
    guard: StructureGuardOptions = field(default_factory=StructureGuardOptions)
    #: Places are matched in parallel on ``executor.workers`` local threads (0 = one per CPU).
    executor: ExecutorOptions = field(default_factory=ExecutorOptions)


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

    options: NodeMatchingOptions

    def __init__(self, name: str, options: NodeMatchingOptions) -> None:
        super().__init__(name, options)
        self._places: dict[str, list[_MapImage]] = {}
        self._images: dict[int, _MapImage] = {}
        self._pool: ThreadPoolExecutor | None = None
        self._workers = 1

    def prepare(self, map_data: MapData) -> None:
        """Hold every image's matching descriptors in memory, grouped by place."""
        self.use_map_settings(map_data)
        use_root = self.options.matching.rootsift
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
        workers = self.options.executor.workers or default_workers()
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
        decision = self.options.decision
        started = time.perf_counter()
        query = descriptors_for_matching(features.descriptors, self.options.matching.rootsift)
        query_tree = None
        if not all(
            use_brute_force(len(query), len(i.descriptors), self.options.matching)
            for i in self._images.values()
        ):
            query_tree = KdTreeIndex(query, self.options.matching)
        with single_threaded_libraries(self._workers > 1):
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
                image_id=int(image_ids[k]),
                image=self._images[int(image_ids[k])].name,
                place=self._images[int(image_ids[k])].place,
                score=float(scores[k]),
                forward=int(forward[k]),
                reverse=int(reverse[k]),
                mutual=int(mutual[k]),
            )
            for k in order
        ]
        best = candidates[0]
        return self.answer(
            features,
            candidates,
            view_pose=self._images[best.image_id].pose,
            uncertain_reason=(
                f"best score {best.score:g} is below {decision.uncertain_below:g}: try again"
            ),
            timings={"matching_ms": matching_ms, "decision_ms": elapsed_ms(decided)},
        )

    def _match_place(
        self, query: np.ndarray, query_tree: KdTreeIndex | None, images: list[_MapImage]
    ) -> _PlaceResult:
        options = self.options.matching
        counts = []
        for image in images:
            image.tree = tree_if_needed(image.tree, image.descriptors, len(query), options)
            counts.append(match_counts(query, image.descriptors, options, query_tree, image.tree))
        return _PlaceResult(np.array([i.id for i in images], dtype=np.int64), counts)


THESIS = MethodSpec(
    name="thesis-sift",
    description=(
        "SIFT node matching (the thesis): k-d tree or exact matching with the squared ratio "
        "test t = 0.49, forward and reverse, image score 2·min(forward, reverse), best place "
        "wins, 'uncertain' below 20. Matches every map image (linear in the map)."
    ),
    options=NodeMatchingOptions(),
    localizer=NodeMatchingLocalizer,
    reproduces="SIFT node matching (a thesis)",
)

EXHAUSTIVE = MethodSpec(
    name="visloc-exhaustive",
    description=(
        "visloc's first default, kept as the exhaustive baseline: RootSIFT, ratio 0.8, mutual "
        "nearest neighbours against every map image; the image score is the number of mutual "
        "matches, 'uncertain' below 12 (linear in the map)."
    ),
    options=NodeMatchingOptions(
        matching=MatchOptions(ratio_squared=0.64, rootsift=True, mutual=True),
        decision=NodeDecisionOptions(score="mutual", uncertain_below=12.0),
    ),
    localizer=NodeMatchingLocalizer,
)

METHODS = [THESIS, EXHAUSTIVE]
