"""The default's map split into shards and asked as one: which shard holds which image
(:func:`partition`), a shard that loads its share from the database by itself
(:class:`StoredShard`, the state of a cluster actor in
:mod:`visloc.methods.placevote.ray_shards`), and :class:`ShardSet`, which fans the localizer's
questions (:class:`~visloc.methods.placevote.search.ImageSearch`) out to several shards and
merges their answers bit-identically to one shard's.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import Any

import numpy as np

from visloc.errors import IncompatibleMapError
from visloc.features.options import FeatureSettings
from visloc.features.registry import local_feature
from visloc.index.inverted_file import InvertedFile, top_k
from visloc.methods.placevote.index import KEY, RetrievalIndex
from visloc.methods.placevote.search import (
    ImageMatches,
    NotHeldError,
    Shard,
    VerificationOptions,
    cell_count,
    word_cells,
)
from visloc.types import Features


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


class StoredShard(Shard):
    """Shard ``number`` of ``count`` of a stored map, loaded from the database by itself
    (a cluster actor's state): its images' features in memory, its rows of the index."""

    def __init__(
        self, url: str, map_name: str, number: int, count: int, cache_mb: int = 256
    ) -> None:
        self._url, self._map_name = url, map_name
        self._number, self._count = number, count
        self._features: dict[int, Features] = {}
        from visloc.store import MapStore

        with MapStore.open(url) as store:
            stored = FeatureSettings.from_dict(store.map_info(map_name).feature_options)
        super().__init__(
            self._read_own,
            InvertedFile.build([], np.zeros(0, np.int64), 1),
            {},
            np.zeros(0, np.int64),
            cache_mb,
            feature=local_feature(stored.extractor),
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
            self._n_cells = cell_count(cells)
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
