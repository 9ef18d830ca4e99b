"""The default pipeline's options, one section per stage (``--set section.field=value``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from visloc.config import bounded
from visloc.engine.executor import ExecutorOptions
from visloc.methods.placevote.search import VerificationOptions

__all__ = [
    "DecisionOptions",
    "MemoryOptions",
    "PoseOptions",
    "QueryOptions",
    "RetrievalOptions",
    "ShardOptions",
    "VerificationOptions",
    "VislocOptions",
    "VotingOptions",
]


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
class FollowOptions:
    """A tracked frame followed where the tracker expects it (:meth:`VislocLocalizer.follow`)."""

    #: Where the map has 3-D and the tracker a predicted pose: match by projection first
    #: (:mod:`visloc.methods.placevote.guided`), the verified follow only where that fails.
    guided: bool = True
    #: The window around a projected point, as a share of the image's longer side (0.04:
    #: 26 px at 640 px, a turn of ~3 degrees between frames at a 520 px focal length).
    window: float = bounded(0.025, 0.001, 1.0)
    #: The expected images whose points are projected, most likely first (consecutive map
    #: images see mostly the same points: each more costs as much again).
    images: int = bounded(1, 1, 100)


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


@dataclass(frozen=True)
class MemoryOptions:
    """What the localizer keeps in memory besides the index."""

    #: Matchable descriptors (quantized RootSIFT, int16) of recently shortlisted images, by LRU.
    matchable_cache_mb: int = bounded(256, 0, 1_000_000)


@dataclass(frozen=True)
class ShardOptions:
    """The map's shards on a Ray cluster (with ``executor.kind = "ray"``: the map is split into
    ``count`` shards, each a named actor that holds its images' features and its rows of the
    index, shared by every caller; with "local" this process holds the index and reads
    features through a bounded cache)."""

    #: Shards of the map on the cluster (0: one per CPU of the cluster).
    count: int = bounded(0, 0, 1024)
    #: Seconds a call to the shards may take before the query fails (a shard being
    #: restarted after a crash reloads its images first).
    timeout_s: float = bounded(120.0, 1.0, 3600.0)
    #: BLAS threads of each shard (0: the cluster's CPUs divided among the shards).
    threads: int = bounded(0, 0, 1024)


@dataclass(frozen=True)
class VislocOptions:
    """Options of the default pipeline."""

    query: QueryOptions = field(default_factory=QueryOptions)
    executor: ExecutorOptions = field(default_factory=ExecutorOptions)
    memory: MemoryOptions = field(default_factory=MemoryOptions)
    shards: ShardOptions = field(default_factory=ShardOptions)
    retrieval: RetrievalOptions = field(default_factory=RetrievalOptions)
    voting: VotingOptions = field(default_factory=VotingOptions)
    verification: VerificationOptions = field(default_factory=VerificationOptions)
    pose: PoseOptions = field(default_factory=PoseOptions)
    follow: FollowOptions = field(default_factory=FollowOptions)
    decision: DecisionOptions = field(default_factory=DecisionOptions)
