"""visloc's default pipeline: retrieval -> place-level matching -> verification -> pose.

1. RootSIFT query features (at most ``query.max_features``, strongest first).
2. Retrieval: the query's words in the vocabulary tree, tf-idf over the inverted file, the
   ``retrieval.shortlist`` best images (cost: the postings of the query's words, not the map).
3. Place-level matching (``visloc.matching.places``): each query feature's nearest neighbour
   in every shortlisted image; it votes for a place when its match there is clearly closer
   than in any competing place. Places within ``voting.hops`` of each other in the map's
   graph do not compete, and a place's score sums the votes of its neighbourhood.
4. Verification of the best place's images: mutual matches, then a two-view model (MAGSAC++);
   the view is the image with most inliers.
5. Pose, where the map has 3-D points: the verified images' 2D-3D matches pooled, pycolmap's
   LO-RANSAC and refinement with the query camera (given, EXIF, the view's, or estimated).
6. Decision: ``not_found`` when the best place has fewer than ``decision.min_votes`` or its
   best view fewer than ``decision.min_inliers`` inliers; ``ambiguous`` when a competing place
   scores more than 1 / ``decision.place_ratio`` of the best; else ``localized``.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from visloc.config import bounded
from visloc.errors import IncompatibleMapError
from visloc.features.sift import rootsift
from visloc.geometry.places import assign_to_places
from visloc.geometry.pose import estimate_pose_colmap
from visloc.index.inverted_file import InvertedFile
from visloc.index.vocabulary_tree import VocabularyTree
from visloc.matching.places import (
    MAX_REACH_PAIRS,
    competitors,
    place_distances,
    place_reach,
    place_votes,
    reach_steps,
)
from visloc.methods.base import (
    ARTEFACT_NAME,
    FeatureLocalizer,
    elapsed_ms,
    stored_artefact,
    view_of,
)
from visloc.methods.visloc.index import KEY, RetrievalIndex
from visloc.methods.visloc.search import (
    ImageMatches,
    ImageSearch,
    Shard,
    VerificationOptions,
    word_cells,
)
from visloc.store import MapData
from visloc.types import (
    Camera,
    CameraPose,
    CameraSource,
    Candidate,
    Features,
    Localization,
    PlaceScore,
)

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class QueryOptions:
    """Bounds on the query."""

    #: The strongest features kept (bounds the cost a textured or noisy upload can cause).
    max_features: int = bounded(4000, 25, 100_000)


@dataclass(frozen=True)
class RetrievalOptions:
    """The shortlist."""

    #: Map images scored by the inverted file that go on to place-level matching...
    shortlist: int = bounded(100, 1, 1000)
    #: ...but at most this share of the map: a shortlist holding nearly the whole map keeps
    #: the distant look-alikes the retrieval would have dropped (measured on the corridor).
    max_share: float = bounded(0.5, 0.0, 1.0)


@dataclass(frozen=True)
class VotingOptions:
    """Place-level matching."""

    #: A feature votes when its best match in a place is closer than this times (squared
    #: distances) its best match in any competing place: 0.8 is a distance ratio of 0.89.
    ratio_squared: float = bounded(0.8, 0.0, 1.0)
    #: Each query feature is compared with the map features in its this many nearest top
    #: words of the vocabulary tree (0: with every feature of the shortlisted images). 8 of
    #: 256 answered as exhaustively on ie-tower, the corridor and 7-Scenes, 20-28 % faster
    #: (docs/results.md §7).
    cells: int = bounded(8, 0, 1024)
    #: Places within this many edges of each other do not compete; -1: chosen from the map,
    #: the most hops (up to 5, at least 1 where the map has edges) at which images still look
    #: alike — see :func:`auto_hops`.
    hops: int = bounded(-1, -1, 20)
    #: With ``hops = -1``: images h hops apart look alike when their median retrieval
    #: similarity is at least this many times that of images far apart in the same part of
    #: the graph (docs/results.md §6).
    neighbour_similarity: float = bounded(2.5, 1.0, 1000.0)
    #: Place-level matching compares the query's this many strongest features (0: all of
    #: them)...
    query_features: int = bounded(0, 0, 100_000)
    #: ...with each shortlisted image's this many strongest (0: all). Verification and the
    #: pose still match every feature of both.
    map_features: int = bounded(0, 0, 100_000)


@dataclass(frozen=True)
class PoseOptions:
    """The metric camera pose, where the map has 3-D points."""

    enabled: bool = True
    reprojection_px: float = bounded(4.0, 0.1, 100.0)
    #: The 2D-3D matches pooled: the verified images' geometric "inliers", or all their
    #: "mutual" matches (the pose's own RANSAC sorts them).
    matches: Literal["inliers", "mutual"] = "inliers"
    #: The neighbourhood's best-voted images pooled: beyond those the decision verified, more
    #: are verified for the pose alone. Views further apart see the scene from more sides,
    #: and their depth errors average out (docs/results.md §9).
    images: int = bounded(6, 1, 100)
    #: Fewer inliers: "pose unknown" (the chance level on images of other buildings).
    min_inliers: int = bounded(30, 4, 100_000)
    #: A query camera that is not known: "map" (the view's intrinsics, the same sensor) or
    #: "estimate" (the focal length with the pose).
    unknown_camera: Literal["map", "estimate"] = "map"


@dataclass(frozen=True)
class DecisionOptions:
    """When an answer is confident."""

    #: The best place's score (weighted votes) must reach this...
    min_votes: float = bounded(5.0, 0.0, 1e9)
    #: ...its best view this many verified inliers...
    min_inliers: int = bounded(12, 0, 100_000)
    #: ...and the best competing place score at most 1 / place_ratio of it.
    place_ratio: float = bounded(2.0, 1.0, 1000.0)
    top_k: int = bounded(5, 1, 1000)


Decision = Literal["localized", "ambiguous", "not_found"]


def decide(
    score: float, rival: float, view_inliers: int, evidence_inliers: int, options: DecisionOptions
) -> Decision:
    """The answer's status from its evidence: the best place's score and the best competing
    place's, the view's verified inliers and the most any verified image has."""
    if evidence_inliers < options.min_inliers:
        return "not_found"
    if (
        score < options.min_votes
        or view_inliers < options.min_inliers
        or rival * options.place_ratio > score
    ):
        return "ambiguous"
    return "localized"


@dataclass(frozen=True)
class MemoryOptions:
    """What the localizer keeps in memory besides the index."""

    #: Matchable descriptors (quantized RootSIFT, int16) of recently shortlisted images, by LRU.
    matchable_cache_mb: int = bounded(256, 0, 1_000_000)


@dataclass(frozen=True)
class ShardOptions:
    """Where the map's images are searched: here, or in shards on a Ray cluster."""

    #: "local": this process holds the index and reads features through a bounded cache;
    #: "ray": the map is split into ``count`` shards, each a named actor on a Ray cluster
    #: that holds its images' features and its rows of the index (shared by every caller).
    executor: Literal["local", "ray"] = "local"
    #: Shards of the map on the cluster (0: one per CPU of the cluster).
    count: int = bounded(0, 0, 1024)
    #: The cluster ("host:port" or "auto"; "": start one on this machine).
    ray_address: str = ""
    #: Seconds a call to the shards may take before the query fails (a shard being
    #: restarted after a crash reloads its images first).
    timeout_s: float = bounded(120.0, 1.0, 3600.0)
    #: BLAS threads of each shard (0: the cluster's CPUs divided among the shards).
    threads: int = bounded(0, 0, 1024)


@dataclass(frozen=True)
class VislocOptions:
    """Options of the default pipeline."""

    query: QueryOptions = field(default_factory=QueryOptions)
    memory: MemoryOptions = field(default_factory=MemoryOptions)
    shards: ShardOptions = field(default_factory=ShardOptions)
    retrieval: RetrievalOptions = field(default_factory=RetrievalOptions)
    voting: VotingOptions = field(default_factory=VotingOptions)
    verification: VerificationOptions = field(default_factory=VerificationOptions)
    pose: PoseOptions = field(default_factory=PoseOptions)
    decision: DecisionOptions = field(default_factory=DecisionOptions)


def stored_inverted_file(map_data: MapData) -> InvertedFile:
    """The index's inverted file read on its own from the map's store (a front end of shards
    on a cluster holds only the tree)."""
    from visloc.store import MapStore

    with MapStore.open(map_data.source) as store:
        found = store.load_artefact(map_data.info.name, KEY, ARTEFACT_NAME, prefix="inverted.")
    if found is None:
        raise IncompatibleMapError(
            f"map {map_data.info.name!r} has no visloc index: run 'visloc map index'"
        )
    return InvertedFile.from_arrays(found[1], "inverted.")


#: The most hops ``voting.hops = -1`` picks.
MAX_AUTO_HOPS = 5
#: Image pairs compared at each distance (and far apart) to pick it: a fixed sample, so the
#: choice costs the same on any map.
HOP_SAMPLES = 500


def auto_hops(
    row_place: np.ndarray,
    edges: list[tuple[int, int]],
    n_places: int,
    likeness: Likeness | None = None,
    *,
    factor: float = 2.5,
) -> int:
    """The neighbourhood radius for ``voting.hops = -1``; ``row_place[r]`` is the place of
    indexed image r.

    With the map's :class:`Likeness`, the largest h ≤ :data:`MAX_AUTO_HOPS` such that images
    1..h hops apart still look alike (:meth:`Likeness.radius`): a dense corridor's images
    share words for several frames, a sparse loop's only with the next one. At least 1 where
    the map has edges. Without it (too few image pairs far apart to compare with): the
    smallest radius whose neighbourhood holds about 5 images.
    """
    if not edges:
        return 0
    if likeness is not None:
        return likeness.radius(factor)
    sizes = np.bincount(row_place, minlength=n_places)
    covered = 0
    for covered, reach in enumerate(
        itertools.islice(reach_steps(n_places, edges), MAX_AUTO_HOPS), start=1
    ):
        if np.median(reach @ sizes) >= 5:
            return covered
    return covered  # MAX_AUTO_HOPS, or fewer where the reach hit its cap


@dataclass(frozen=True)
class Likeness:
    """How alike a map's images look by their distance in the place graph."""

    #: Median retrieval similarity of image pairs in the same part of the graph further
    #: apart than any distance measured (:data:`MAX_AUTO_HOPS` hops on all but dense graphs)...
    far: float
    #: ...and of pairs exactly 1, 2, ... hops apart.
    by_hops: list[float]

    def radius(self, factor: float) -> int:
        """The most hops h at which images 1..h apart have at least ``factor`` times the far
        pairs' similarity (at least 1)."""
        radius = 1
        for hops, alike in enumerate(self.by_hops, start=1):
            if alike <= 0 or alike < factor * self.far:
                break
            radius = hops
        return radius


def neighbour_likeness(
    row_place: np.ndarray,
    edges: list[tuple[int, int]],
    n_places: int,
    similarity: Callable[[np.ndarray, np.ndarray], np.ndarray],
    *,
    seed: int = 0,
) -> Likeness | None:
    """:class:`Likeness` from :data:`HOP_SAMPLES` random image pairs at each distance and
    as many far apart; None where too few image pairs lie far apart."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    levels = place_distances(n_places, edges, MAX_AUTO_HOPS)
    if not levels or len(row_place) < 2:
        return None
    rng = np.random.default_rng(seed)
    a, b = np.asarray(edges, np.int64).T
    graph = sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(n_places, n_places))
    _, component = connected_components(graph, directed=False)
    near = np.concatenate([lo * n_places + hi for lo, hi in levels])
    # Far pairs: a random image of a linked part of the graph and another of the same part
    # (a map can be mostly places without edges, which say nothing about distance).
    row_component = component[row_place]
    linked = np.flatnonzero(np.bincount(component[np.unique(row_place)])[row_component] > 1)
    if len(linked) < 2:
        return None
    by_component = linked[np.argsort(row_component[linked], kind="stable")]
    sizes = np.bincount(row_component[by_component], minlength=component.max() + 1)
    offsets = np.cumsum(sizes) - sizes
    first = by_component[rng.integers(0, len(by_component), 20 * HOP_SAMPLES)]
    part = row_component[first]
    second = by_component[offsets[part] + rng.integers(0, sizes[part])]
    pa, pb = row_place[first], row_place[second]
    far = (pa != pb) & ~np.isin(np.minimum(pa, pb) * n_places + np.maximum(pa, pb), near)
    if far.sum() < HOP_SAMPLES // 5:
        return None
    far_alike = float(np.median(similarity(first[far][:HOP_SAMPLES], second[far][:HOP_SAMPLES])))
    order = np.argsort(row_place, kind="stable")
    counts = np.bincount(row_place, minlength=n_places)
    starts = np.cumsum(counts) - counts
    by_hops = []
    for lo, hi in levels:
        held = (counts[lo] > 0) & (counts[hi] > 0)
        lo, hi = lo[held], hi[held]
        if len(lo) == 0:
            break
        chosen = rng.choice(len(lo), min(HOP_SAMPLES, len(lo)), replace=False)
        # One random image of each place of a chosen pair.
        at_a = order[starts[lo[chosen]] + rng.integers(0, counts[lo[chosen]])]
        at_b = order[starts[hi[chosen]] + rng.integers(0, counts[hi[chosen]])]
        by_hops.append(float(np.median(similarity(at_a, at_b))))
    return Likeness(far_alike, by_hops)


@dataclass
class _Verified:
    position: int  # in the shortlist
    matches: ImageMatches

    @property
    def inliers(self) -> np.ndarray:
        """Which mutual matches agree with the two-view model."""
        return self.matches.inliers


class VislocLocalizer(FeatureLocalizer):
    """Retrieval-first localization with place-level matching (see the module docstring)."""

    options: VislocOptions

    def prepare(self, map_data: MapData) -> None:
        """Load the index, or attach to the map's shards on a cluster; features are read on
        demand (``map_data.features`` may be a bounded cache over the store)."""
        self.use_map_settings(map_data)
        self._map = map_data
        self._images = {i.id: i for i in map_data.images}
        self.search: ImageSearch
        inverted: InvertedFile | None = None
        if self.options.shards.executor == "ray":
            from visloc.engine.ray_shards import attach_shards

            self.tree, self.search = attach_shards(map_data, self.options.shards, self.options)
            indexed = set(self.search.owner)
        else:
            index = stored_artefact(map_data, KEY, RetrievalIndex, self.name)
            inverted = index.inverted
            self.tree = index.tree
            self.search = Shard(
                map_data.features_of,
                index.inverted,
                index.feature_words,
                word_cells(index),
                self.options.memory.matchable_cache_mb,
            )
            indexed = set(index.inverted.image_ids.tolist())
        if indexed - set(self._images):
            raise IncompatibleMapError(
                f"map {map_data.info.name!r}: its visloc index names images the map no longer "
                "has: run 'visloc map index --replace'"
            )
        self._n_indexed = len(indexed)
        number = {p.id: k for k, p in enumerate(map_data.places)}
        self._place_names = [p.name for p in map_data.places]
        self._place_of = {i.id: number[i.place_id] for i in map_data.images}
        edges = [(number[a], number[b]) for a, b, _ in map_data.edges]
        self.hops = self.options.voting.hops
        #: How alike the map's images look by graph distance (where it chose the hops).
        self.likeness: Likeness | None = None
        if self.hops < 0 and not edges:
            self.hops = 0
        elif self.hops < 0:
            if inverted is None:
                inverted = stored_inverted_file(map_data)
            ids = inverted.image_ids
            row_place = np.array([self._place_of[int(i)] for i in ids], np.int64)
            self.likeness = neighbour_likeness(
                row_place, edges, len(number), inverted.pair_similarity
            )
            self.hops = auto_hops(
                row_place,
                edges,
                len(number),
                self.likeness,
                factor=self.options.voting.neighbour_similarity,
            )
        self._reach, covered = place_reach(len(number), edges, self.hops, max_pairs=MAX_REACH_PAIRS)
        if covered < self.hops:
            _log.warning(
                "map %r: voting.hops=%d reaches more than %d place pairs; using %d hops",
                map_data.info.name,
                self.hops,
                MAX_REACH_PAIRS,
                covered,
            )
            self.hops = covered
        centres = [p.attributes.get("centre") for p in map_data.places]
        # Places clustered from poses: a metric answer names the place by the same rule.
        self._centres = np.array(centres, np.float64) if centres and None not in centres else None
        self._heading_weight = (
            float(map_data.places[0].attributes.get("heading_weight", 1.0)) if centres else 1.0
        )
        self._has_points = self.search.has_points()

    def close(self) -> None:
        """Let go of the image search (shards on a cluster stay up for other callers)."""
        search = getattr(self, "search", None)
        if search is not None:
            search.close()

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Where was this image taken? (see the module docstring)."""
        options = self.options
        features, timings = self.extract(rgb)
        features = features.subset(options.query.max_features)
        too_few = self.too_few_features(features, timings)
        if too_few is not None:
            return too_few
        started = time.perf_counter()
        query = rootsift(features.descriptors)
        ids, similarity, query_cells = self.retrieve(query, self._shortlist_size())
        if (
            self.search.indexed != self._n_indexed
            or not {int(i) for i in ids} <= self._images.keys()
        ):
            # The map changed since this process prepared (its shards were synced, or they
            # return images it has not seen): follow it, and ask again.
            self._follow_map()
            ids, similarity, query_cells = self.retrieve(query, self._shortlist_size())
            if not {int(i) for i in ids} <= self._images.keys():
                name = self._map.info.name
                raise IncompatibleMapError(
                    f"map {name!r}: its shards hold images the map does not: run "
                    f"'visloc cluster sync --map {name}'"
                )
        timings["retrieval_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        voting = options.voting
        strongest = voting.query_features
        # The query itself when it is not cut: a cluster shares it once for both rounds.
        voters = query if not strongest or strongest >= len(query) else query[:strongest]
        cells = query_cells[: len(voters)] if voting.cells > 0 else None
        best = self.search.nearest(voters, ids, cells, voting.map_features)
        timings["matching_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        map_places = np.array([self._place_of[int(i)] for i in ids], np.int64)
        places, image_place = np.unique(map_places, return_inverse=True)
        competes = competitors(places, self._reach)
        votes = place_votes(best, image_place, competes, options.voting.ratio_squared)
        near = ~competes  # a place's neighbourhood among the candidates (itself included)
        scores = near.astype(np.float64) @ votes.votes
        ranked = np.argsort(-scores, kind="stable")
        winner = int(ranked[0])
        # A rival place gets only the votes the winner's neighbourhood cannot claim.
        own = near[winner].astype(np.float64)
        rival_scores = near.astype(np.float64) @ (votes.votes * (1.0 - own))
        rivals = rival_scores[competes[winner]]
        rival = float(rivals.max()) if len(rivals) else 0.0
        timings["voting_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        region = np.flatnonzero(near[winner][image_place])
        image_votes = self._image_votes(votes.voter_place, best, image_place, region)
        # The region's best-voted images, and the retrieval's two best wherever they are:
        # when no feature tells places apart, these still show whether the scene is here.
        by_votes = region[np.argsort(-image_votes[region], kind="stable")]
        home = [k for k in by_votes.tolist() if image_place[k] == winner][:1]
        first = [*home, *by_votes[: options.verification.images].tolist(), 0, 1]
        chosen = list(dict.fromkeys(first))
        chosen = [k for k in chosen if k < len(ids)]
        verified = self._verify(query, features, ids, chosen)
        timings["verification_ms"] = elapsed_ms(started)
        inliers = {v.position: int(v.inliers.sum()) for v in verified}
        decision = options.decision
        in_region = [v for v in verified if near[winner][image_place[v.position]]]
        at_home = [v for v in in_region if image_place[v.position] == winner]
        view = max(
            at_home or in_region or verified,
            key=lambda v: (inliers[v.position], image_votes[v.position]),
        )
        # Evidence that the scene is in the map at all: the best verified image anywhere.
        evidence = max(inliers.values())
        view_inliers = inliers[view.position]
        camera_pose = None
        if options.pose.enabled and self._has_points and evidence >= decision.min_inliers:
            started = time.perf_counter()
            more = [k for k in by_votes[: options.pose.images].tolist() if k not in inliers]
            pooled = verified + self._verify(query, features, ids, more) if more else verified
            camera_pose = self._pose(features, rgb.shape, camera, pooled, ids, view)
            timings["pose_ms"] = elapsed_ms(started)
        candidates = self._candidates(ids, image_votes, verified, view.position)
        place_scores = [
            PlaceScore(self._place_names[int(places[k])], float(scores[k])) for k in ranked[:5]
        ]
        view_id = int(ids[view.position])
        view_candidate = next(c for c in candidates if c.image_id == view_id)
        answer = Localization(
            status="localized",
            method=self.name,
            n_features=len(features),
            place=self._place_names[self._answer_place(view_id, camera_pose)],
            score=float(scores[winner]),
            view=view_of(view_candidate, self._images[view_id].pose),
            camera_pose=camera_pose,
            candidates=candidates[: decision.top_k],
            places=place_scores,
            timings=timings,
            details={
                "shortlist": len(ids),
                "hops": self.hops,
                "voters": int((votes.voter_place >= 0).sum()),
                "view_inliers": view_inliers,
                "evidence_inliers": evidence,
                "verified": [
                    {
                        "image": self._images[int(ids[v.position])].name,
                        "place": self._place_names[self._place_of[int(ids[v.position])]],
                        "inliers": inliers[v.position],
                        "place_score": float(scores[image_place[v.position]]),
                    }
                    for v in verified
                ],
                "rival_score": rival,
                "retrieval_top_similarity": float(similarity[0]) if len(similarity) else 0.0,
            },
        )
        answer.status = decide(float(scores[winner]), rival, view_inliers, evidence, decision)
        if answer.status == "not_found":
            answer.reason = (
                f"nothing in this map agrees with the image: the best view has {evidence} "
                f"verified matches (needs {decision.min_inliers})"
            )
            answer.camera_pose = answer.place = answer.view = None
        elif answer.status == "ambiguous":
            close = [PlaceScore(self._place_names[int(places[winner])], float(scores[winner]))]
            close += [
                PlaceScore(self._place_names[int(places[k])], float(rival_scores[k]))
                for k in np.argsort(-rival_scores, kind="stable")
                if competes[winner][k] and rival_scores[k] * decision.place_ratio > scores[winner]
            ]
            # Places whose images verify strongly although no feature told them apart.
            seen = {p.place for p in close}
            for v in sorted(verified, key=lambda v: -inliers[v.position]):
                name = self._place_names[self._place_of[int(ids[v.position])]]
                if inliers[v.position] >= decision.min_inliers and name not in seen:
                    close.append(PlaceScore(name, float(scores[image_place[v.position]])))
                    seen.add(name)
            answer.places = close
            answer.reason = "ambiguous between " + ", ".join(
                f"{p.place} ({p.score:.1f})" for p in close
            )
        return answer

    def retrieve(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``k`` map images the inverted file scores highest for RootSIFT descriptors
        ``query``: their ids, tf-idf similarities, and each feature's vocabulary cells."""
        tree: VocabularyTree = self.tree
        query_cells = tree.top_cells(query, max(1, self.options.voting.cells))
        words = tree.assign(query, query_cells[:, 0])
        ids, similarity = self.search.top(words, k)
        return ids, similarity, query_cells

    def _follow_map(self) -> None:
        """Read the map's metadata again and attach anew: attaching syncs shards that do not
        hold exactly the map's images (added or removed since)."""
        from visloc.store import MapStore

        with MapStore.open(self._map.source) as store:
            fresh = store.load_map(self._map.info.name, features="none", artefacts=False)
        fresh.features = self._map.features
        self.prepare(fresh)

    def _shortlist_size(self) -> int:
        """The shortlist: ``retrieval.shortlist`` images, at most ``max_share`` of the map."""
        retrieval = self.options.retrieval
        return min(retrieval.shortlist, max(1, int(retrieval.max_share * self._n_indexed)))

    def _answer_place(self, view_id: int, camera_pose: CameraPose | None) -> int:
        """The view's place; for places made from poses, the place whose centre is nearest
        the estimated camera pose (the view can sit just across a place boundary)."""
        if camera_pose is None or self._centres is None:
            return self._place_of[view_id]
        pose = np.asarray(camera_pose.camera_to_world, np.float64)[None]
        return int(assign_to_places(pose, self._centres, self._heading_weight)[0])

    def _image_votes(
        self, voter_place: np.ndarray, best: np.ndarray, image_place: np.ndarray, region: np.ndarray
    ) -> np.ndarray:
        """Per shortlisted image: the voting features whose nearest image (within the place
        they voted for) is this one."""
        counts = np.zeros(best.shape[1])
        voting = np.flatnonzero(voter_place >= 0)
        if len(voting) == 0:
            return counts
        masked = np.where(image_place[None, :] == voter_place[voting, None], best[voting], np.inf)
        np.add.at(counts, masked.argmin(axis=1), 1.0)
        counts[np.setdiff1d(np.arange(len(counts)), region)] *= 0.0
        return counts

    def _verify(
        self, query: np.ndarray, features: Features, ids: np.ndarray, order: list[int]
    ) -> list[_Verified]:
        """Mutual matches and a two-view model for some shortlisted images (positions)."""
        found = self.search.verify(
            query,
            features.keypoints,
            [int(ids[position]) for position in order],
            self.options.verification,
        )
        return [_Verified(int(p), m) for p, m in zip(order, found, strict=True)]

    def _pose(
        self,
        features: Features,
        shape: tuple[int, ...],
        camera: Camera | None,
        verified: list[_Verified],
        ids: np.ndarray,
        view: _Verified,
    ) -> CameraPose | None:
        """The camera pose from the verified images' 2D-3D matches (one 3-D point per query
        feature: its match in the image with most inliers)."""
        options = self.options.pose
        height, width = shape[:2]
        pooled_rows, pooled_points = [np.zeros(0, np.int64)], [np.zeros((0, 3))]
        for entry in sorted(verified, key=lambda v: -int(v.inliers.sum())):
            points = entry.matches.points3d
            if points is None:
                continue
            keep = entry.inliers if options.matches == "inliers" else slice(None)
            pooled_rows.append(entry.matches.query_rows[keep])
            pooled_points.append(points[keep])
        all_rows = np.concatenate(pooled_rows).astype(np.int64)
        all_points = np.concatenate(pooled_points).astype(np.float64)
        finite = np.isfinite(all_points).all(axis=1)
        all_rows, all_points = all_rows[finite], all_points[finite]
        # A query feature's first match wins: the one in the image with most inliers.
        rows, first = np.unique(all_rows, return_index=True)
        if len(rows) < options.min_inliers:
            return None
        world = all_points[first]
        pixels = features.keypoints[rows, :2].astype(np.float64)
        source: CameraSource
        if camera is not None:
            K, source = camera.matrix(), camera.source
        else:
            view_K = self._images[int(ids[view.position])].intrinsics
            if options.unknown_camera == "map" and view_K is not None:
                K, source = view_K, "map"
            else:
                K, source = None, "estimated"
        found = estimate_pose_colmap(
            world,
            pixels,
            (width, height),
            K=K,
            initial_focal=1.2 * max(width, height),
            reprojection_px=options.reprojection_px,
            min_inliers=options.min_inliers,
        )
        if found is None:
            return None
        estimate, used = found
        inliers = int(estimate.inliers.sum())
        return CameraPose.of(
            estimate.camera_to_world,
            estimator="pnp",
            inliers=inliers,
            K=used,
            camera=source,
            confidence=float(min(1.0, inliers / (3.0 * options.min_inliers))),
        )

    def _candidates(
        self, ids: np.ndarray, image_votes: np.ndarray, verified: list[_Verified], view: int
    ) -> list[Candidate]:
        """The shortlist ranked: the view, then by votes (the best place's images have them),
        verified images before the others."""
        checked = {v.position: v for v in verified}
        order = sorted(
            range(len(ids)),
            key=lambda k: (k != view, -image_votes[k], k not in checked, k),
        )
        out = []
        for k in order:
            image_id = int(ids[k])
            entry = checked.get(k)
            out.append(
                Candidate(
                    image_id=image_id,
                    image=self._images[image_id].name,
                    place=self._place_names[self._place_of[image_id]],
                    score=float(image_votes[k]),
                    mutual=None if entry is None else len(entry.matches.query_rows),
                    inliers=None if entry is None else int(entry.inliers.sum()),
                )
            )
        return out
