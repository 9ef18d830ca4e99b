"""Where the default pipeline's map images live, and the three questions it asks of them.

A :class:`Shard` holds a share of a map's images: their stored features, their rows of the
inverted file, their features' words. The localizer asks: which images does the inverted file
score highest (``top``), how near is each query feature to each shortlisted image
(``nearest``), and which matches of a few images agree geometrically (``verify``). Over the
whole map that is one shard in this process; on a cluster it is several shards, each in its
own actor (``visloc.engine.ray_shards``), and :class:`ShardSet` fans the questions out and
merges the answers.

The merged answers are bit-identical to one shard's: a shard scores with the whole map's idf
and each image's own norm; the top-k selection breaks ties by image id; each image's
distances are computed independently of the others (one matrix product per block of whole
images, exact per element).
"""

from __future__ import annotations

import heapq
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from visloc.config import MatchOptions, bounded
from visloc.errors import IncompatibleMapError
from visloc.index.inverted_file import InvertedFile, top_k
from visloc.matching.nn import mutual_matches
from visloc.matching.places import (
    CellRows,
    group_by_cell,
    matchable_sift,
    matchable_unit,
    nearest_in_images,
    nearest_in_images_by_cells,
)
from visloc.matching.verify import Model, geometric_inliers
from visloc.methods.visloc.index import KEY, RetrievalIndex
from visloc.types import Features

FeatureReader = Callable[[list[int]], dict[int, Features]]


class NotHeldError(IncompatibleMapError):
    """A shard was asked about an image it does not hold (its map was synced between the
    caller's retrieval and this call: the next query follows the map)."""


@dataclass
class ImageMatches:
    """One map image's mutual matches with the query, which of them are geometric inliers,
    and the stored 3-D point of each matched map feature (None: the map has no 3-D)."""

    image_id: int
    query_rows: np.ndarray
    map_rows: np.ndarray
    inliers: np.ndarray
    points3d: np.ndarray | None


@dataclass(frozen=True)
class VerificationOptions:
    """Geometric verification of the best place's images (the localizer's ``verification``;
    shards are handed it whole)."""

    model: Model = "fundamental"
    #: The best place's images verified (by their votes).
    images: int = bounded(3, 1, 100)
    threshold_px: float = bounded(3.0, 0.1, 100.0)
    #: Mutual matching before verification (squared ratio 0.64 = ratio 0.8)...
    ratio_squared: float = bounded(0.64, 0.0, 1.0)
    #: ...of the query's and each image's this many strongest features (0: all).
    features: int = bounded(0, 0, 100_000)


class ImageSearch(Protocol):
    """The questions the localizer asks of the map's images (one shard or many)."""

    #: Images searched, as of the last ``top`` (a cluster's shards follow the stored map).
    indexed: int

    def top(self, words: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` images the inverted file scores highest: ids and scores, best first."""

    def nearest(
        self,
        query: np.ndarray,
        image_ids: np.ndarray,
        query_cells: np.ndarray | None,
        map_features: int = 0,
    ) -> np.ndarray:
        """(N, K) each query row's smallest squared distance to each image's features (its
        ``map_features`` strongest; 0: all)."""

    def verify(
        self,
        query: np.ndarray,
        keypoints: np.ndarray,
        image_ids: list[int],
        options: VerificationOptions,
    ) -> list[ImageMatches]:
        """Mutual matches and a two-view model for each of these images, in their order."""

    def has_points(self) -> bool:
        """Whether the map's features carry 3-D points."""

    def close(self) -> None:
        """Release what it holds."""


def word_cells(index: RetrievalIndex) -> np.ndarray:
    """The top-level cell of every leaf word of the index's vocabulary tree."""
    tree = index.tree
    return np.repeat(np.arange(len(tree.top)), np.diff(tree.leaf_starts))


def _cell_count(cells: np.ndarray) -> int:
    """How many top-level cells the leaf words of ``cells`` (from :func:`word_cells`) span."""
    return int(cells.max()) + 1 if len(cells) else 0


def partition(image_ids: np.ndarray, feature_counts: np.ndarray, n_shards: int) -> np.ndarray:
    """The shard of each image: in id order, each to the shard holding fewest features so
    far (lowest shard on ties). Deterministic, balanced by features, and stable as a map
    grows: images added later (higher ids) never move the earlier ones."""
    order = np.argsort(image_ids, kind="stable")
    owner = np.zeros(len(image_ids), np.int64)
    loads = [(0, k) for k in range(n_shards)]
    # A heap over the shards, not the features: one step per image.
    for position in order.tolist():
        load, shard = heapq.heappop(loads)
        owner[position] = shard
        heapq.heappush(loads, (load + int(feature_counts[position]), shard))
    return owner


class Shard:
    """A share of a map's images and of its image index (see the module docstring).

    ``read`` gives stored features by image id: a bounded cache over the store for the whole
    map in one process, or the shard's own images held in memory.
    """

    def __init__(
        self,
        read: FeatureReader,
        inverted: InvertedFile,
        feature_words: Mapping[int, np.ndarray],
        cells: np.ndarray,
        cache_mb: int,
        *,
        label: str = "shard 1/1",
    ) -> None:
        self._read = read
        self.inverted = inverted
        self._feature_words = feature_words
        self._word_cell = cells
        self._n_cells = _cell_count(cells)
        self._cache_limit = cache_mb * 2**20
        #: By (image id, strongest features kept; 0: all).
        self._matchable_rows: OrderedDict[tuple[int, int], CellRows] = OrderedDict()
        self._cache_bytes = 0
        self._lock = threading.Lock()
        self.label = label
        self.queries = 0
        self.started = time.time()

    def owned(self) -> np.ndarray:
        """The ids of the images this shard holds."""
        return self.inverted.image_ids.copy()

    @property
    def indexed(self) -> int:
        """How many images it holds."""
        return len(self.inverted.image_ids)

    def top(self, words: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` images the inverted file scores highest (see :class:`ImageSearch`)."""
        ids, scores, _ = self.ranked(words, k)
        return ids, scores

    def ranked(self, words: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, int]:
        """:meth:`top`, and how many images it holds now (a cluster's callers see a sync)."""
        self.queries += 1
        return (*self.inverted.top(words, k), self.indexed)

    def nearest(
        self,
        query: np.ndarray,
        image_ids: np.ndarray,
        query_cells: np.ndarray | None,
        map_features: int = 0,
    ) -> np.ndarray:
        """Each query row's nearest squared distance in each image (see
        :class:`ImageSearch`); with ``query_cells``, only within the features' nearest cells."""
        images = self._matchable([int(i) for i in image_ids], map_features)
        if query_cells is None:
            return nearest_in_images(query, [image.rows for image in images])
        return nearest_in_images_by_cells(query, query_cells, images)

    def verify(
        self,
        query: np.ndarray,
        keypoints: np.ndarray,
        image_ids: list[int],
        options: VerificationOptions,
    ) -> list[ImageMatches]:
        """Mutual matches, then a two-view model (see :class:`ImageSearch`)."""
        matching = MatchOptions(ratio_squared=options.ratio_squared, matcher="brute")
        ids = [int(i) for i in image_ids]
        stored = self._read(ids)
        strongest = options.features or None
        out = []
        for image_id in ids:
            features = stored[image_id]
            unit = matchable_unit(features.descriptors[:strongest])
            rows, columns = mutual_matches(query[:strongest], unit, matching)
            inliers = geometric_inliers(
                keypoints[rows, :2],
                features.keypoints[columns, :2],
                options.model,
                threshold_px=options.threshold_px,
            )
            points = None if features.points3d is None else features.points3d[columns]
            out.append(ImageMatches(image_id, rows, columns, inliers, points))
        return out

    def has_points(self) -> bool:
        """Whether the first image's features carry 3-D points (a map has them or not)."""
        ids = self.inverted.image_ids
        if len(ids) == 0:
            return False
        return self._read([int(ids[0])])[int(ids[0])].points3d is not None

    def stats(self) -> dict[str, Any]:
        """What the shard holds and has done, for ``visloc cluster status``."""
        return {
            "shard": self.label,
            "images": len(self.inverted.image_ids),
            "matchable_cache_bytes": self._cache_bytes,
            "queries": self.queries,
            "pid": os.getpid(),
            "rss_bytes": resident_bytes(),
            "up_s": round(time.time() - self.started, 1),
        }

    def close(self) -> None:
        """Nothing to release: the features go with the shard."""

    def _matchable(self, image_ids: list[int], map_features: int = 0) -> list[CellRows]:
        """Map images' RootSIFT descriptors (their ``map_features`` strongest; 0: all) grouped
        by cell, from the LRU cache or computed now: only the images it misses are read."""
        cache = self._matchable_rows
        keys = [(i, map_features) for i in image_ids]
        with self._lock:
            found = {key: cache[key] for key in keys if key in cache}
            for key in found:
                cache.move_to_end(key)
        missing = [key for key in keys if key not in found]
        if missing:
            features = self._read([image_id for image_id, _ in missing])
            strongest = map_features or None
            for key in missing:
                image_id = key[0]
                cells = self._word_cell[self._feature_words[image_id]][:strongest]
                rows = matchable_sift(features[image_id].descriptors[:strongest])
                found[key] = self._remember(key, group_by_cell(rows, cells, self._n_cells))
        return [found[key] for key in keys]

    def _remember(self, key: tuple[int, int], grouped: CellRows) -> CellRows:
        """Keep an image's grouped descriptors in the byte-bounded LRU (oldest out first)."""
        cache = self._matchable_rows
        with self._lock:
            if key not in cache and grouped.nbytes <= self._cache_limit:
                cache[key] = grouped
                self._cache_bytes += grouped.nbytes
                while self._cache_bytes > self._cache_limit:
                    _, dropped = cache.popitem(last=False)
                    self._cache_bytes -= dropped.nbytes
        return grouped


def resident_bytes() -> int:
    """This process's resident memory now (Linux), or 0 where it cannot be read."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


class StoredShard(Shard):
    """Shard ``number`` of ``count`` of a stored map, loaded from the database by itself
    (a cluster actor's state): its images' features in memory, its rows of the index."""

    def __init__(
        self, url: str, map_name: str, number: int, count: int, cache_mb: int = 256
    ) -> None:
        self._url, self._map_name = url, map_name
        self._number, self._count = number, count
        self._features: dict[int, Features] = {}
        super().__init__(
            self._read_own,
            InvertedFile.build([], np.zeros(0, np.int64), 1),
            {},
            np.zeros(0, np.int64),
            cache_mb,
            label=f"{number + 1}/{count}",
        )
        self.sync()

    def sync(self) -> dict[str, int]:
        """Follow the stored map: load the images it now owns that it lacks, drop the ones
        it no longer owns, take the index's new idf. Returns the counts of each."""
        from visloc.store import MapStore

        with MapStore.open(self._url) as store:
            found = store.load_artefact(self._map_name, KEY, "index")
            if found is None:
                raise IncompatibleMapError(
                    f"map {self._map_name!r} has no visloc index: run 'visloc map index'"
                )
            index = RetrievalIndex.from_arrays(*found)
            ids = index.inverted.image_ids
            counts = np.array([len(index.feature_words[int(i)]) for i in ids], np.int64)
            mine = ids[partition(ids, counts, self._count) == self._number]
            held = set(self._features)
            wanted = set(mine.tolist())
            new = sorted(wanted - held)
            self._features.update(store.read_features(new) if new else {})
        gone = held - wanted
        for image_id in gone:
            self._features.pop(image_id, None)
        words = {int(i): index.feature_words[int(i)] for i in mine}
        cells = word_cells(index)
        with self._lock:
            # Cached descriptors are grouped by cell: a retrained vocabulary regroups them.
            retrained = not np.array_equal(cells, self._word_cell)
            for key in list(self._matchable_rows):
                image_id = key[0]
                if (
                    retrained
                    or image_id not in words
                    or not np.array_equal(words[image_id], self._feature_words[image_id])
                ):
                    self._cache_bytes -= self._matchable_rows.pop(key).nbytes
            self.inverted = index.inverted.subset(mine)
            self._feature_words = words
            self._word_cell = cells
            self._n_cells = _cell_count(cells)
        return {"images": len(mine), "loaded": len(new), "dropped": len(gone)}

    def stats(self) -> dict[str, Any]:
        """The shard's stats, with its map and the bytes of features it holds."""
        return {
            **super().stats(),
            "map": self._map_name,
            "feature_bytes": sum(f.nbytes for f in self._features.values()),
        }

    def _read_own(self, image_ids: list[int]) -> dict[int, Features]:
        missing = [i for i in image_ids if i not in self._features]
        if missing:
            raise NotHeldError(f"shard {self.label} does not hold image {missing[0]}")
        return {i: self._features[i] for i in image_ids}


#: Runs calls on shards: (shard number, method name, arguments) each; results in order.
Caller = Callable[[list[tuple[int, str, tuple[Any, ...]]]], list[Any]]


def call_directly(shards: list[Any]) -> Caller:
    """A :data:`Caller` over shards in this process."""

    def call(requests: list[tuple[int, str, tuple[Any, ...]]]) -> list[Any]:
        return [getattr(shards[k], method)(*args) for k, method, args in requests]

    return call


class ShardSet:
    """Several shards asked as one (see the module docstring). ``share`` turns a large
    argument sent to several shards into something sent once (a cluster's object store)."""

    def __init__(
        self,
        count: int,
        call: Caller,
        owned: list[np.ndarray],
        share: Callable[[Any], Any] = lambda value: value,
        on_close: Callable[[], None] = lambda: None,
    ) -> None:
        self.count = count
        self._call = call
        self._share = share
        self._on_close = on_close
        self._last_query: tuple[np.ndarray, Any] | None = None
        self._learn_owners(owned)
        self.indexed = len(self.owner)

    def _shared_query(self, query: np.ndarray) -> Any:
        """The query's descriptors shared once for both rounds of one query (place-level
        matching, then verification, given the same array unchanged): the object store holds
        them until the next query (and holding the array keeps its identity from reuse)."""
        last = self._last_query
        if last is not None and last[0] is query:
            return last[1]
        shared = self._share(query)
        self._last_query = (query, shared)
        return shared

    def _learn_owners(self, owned: list[np.ndarray]) -> None:
        self.owner: dict[int, int] = {int(i): k for k, ids in enumerate(owned) for i in ids}

    def _ask_owners(
        self, image_ids: list[int], request: Callable[[list[int]], tuple[str, tuple[Any, ...]]]
    ) -> tuple[list[list[int]], list[Any]]:
        """Each owner's answer about its images: positions in ``image_ids``, and answers."""
        groups = self._by_owner(image_ids)
        requests = [(s, *request([image_ids[p] for p in ps])) for s, ps in groups.items()]
        return list(groups.values()), self._call(requests)

    def top(self, words: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Every shard's top ``k``, merged into the map's top ``k``."""
        shared = self._share(words)
        parts = self._call([(s, "ranked", (shared, k)) for s in range(self.count)])
        self.indexed = sum(p[2] for p in parts)
        ids = np.concatenate([p[0] for p in parts] or [np.zeros(0, np.int64)])
        scores = np.concatenate([p[1] for p in parts] or [np.zeros(0, np.float32)])
        return top_k(ids, scores, k)

    def _by_owner(self, image_ids: list[int]) -> dict[int, list[int]]:
        """Positions of the images in ``image_ids``, grouped by the shard that holds them."""
        groups: dict[int, list[int]] = {}
        for position, image_id in enumerate(image_ids):
            if image_id not in self.owner:
                raise IncompatibleMapError(
                    f"no shard holds image {image_id}: run 'visloc cluster sync'"
                )
            groups.setdefault(self.owner[image_id], []).append(position)
        return groups

    def nearest(
        self,
        query: np.ndarray,
        image_ids: np.ndarray,
        query_cells: np.ndarray | None,
        map_features: int = 0,
    ) -> np.ndarray:
        """Each owner's columns, assembled in the order asked."""
        ids = [int(i) for i in image_ids]
        shared_query, shared_cells = self._shared_query(query), self._share(query_cells)
        groups, parts = self._ask_owners(
            ids,
            lambda own: ("nearest", (shared_query, np.array(own), shared_cells, map_features)),
        )
        out = np.empty((len(query), len(ids)), np.float32)
        for positions, part in zip(groups, parts, strict=True):
            out[:, positions] = part
        return out

    def verify(
        self,
        query: np.ndarray,
        keypoints: np.ndarray,
        image_ids: list[int],
        options: VerificationOptions,
    ) -> list[ImageMatches]:
        """Each image verified on the shard that holds it; results in the order asked."""
        shared_query, shared_keypoints = self._shared_query(query), self._share(keypoints)
        groups, parts = self._ask_owners(
            [int(i) for i in image_ids],
            lambda own: (
                "verify",
                (shared_query, shared_keypoints, own, options),
            ),
        )
        out: list[ImageMatches | None] = [None] * len(image_ids)
        for positions, part in zip(groups, parts, strict=True):
            for position, matches in zip(positions, part, strict=True):
                out[position] = matches
        return [m for m in out if m is not None]

    def has_points(self) -> bool:
        """Asked of the first shard holding an image."""
        holders = sorted(set(self.owner.values()))
        return bool(holders) and bool(self._call([(holders[0], "has_points", ())])[0])

    def stats(self) -> list[dict[str, Any]]:
        """Every shard's stats."""
        return self._call([(s, "stats", ()) for s in range(self.count)])

    def close(self) -> None:
        """Let go of the shards (they stay up for other callers)."""
        self._last_query = None
        self._on_close()
