"""Where the default pipeline's map images live, and the three questions it asks of them.

A :class:`Shard` holds a share of a map's images: their stored features, their rows of the
inverted file, their features' words. The localizer asks: which images does the inverted file
score highest (``top``), how near is each query feature to each shortlisted image
(``nearest``), and which matches of a few images agree geometrically (``verify``). Over the
whole map that is one shard in this process; on a cluster it is several shards, each in its
own actor (:mod:`visloc.methods.placevote.ray_shards`), and
:class:`~visloc.methods.placevote.sharding.ShardSet` fans the questions out and merges the
answers.

The merged answers are bit-identical to one shard's: a shard scores with the whole map's idf
and each image's own norm; the top-k selection breaks ties by image id; each image's
distances are computed independently of the others (one matrix product per block of whole
images, exact per element).
"""

from __future__ import annotations

import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from visloc.config import bounded
from visloc.errors import IncompatibleMapError
from visloc.features.registry import LocalFeature
from visloc.index.inverted_file import InvertedFile
from visloc.matching import hamming
from visloc.matching.cells import CellRows, group_by_cell
from visloc.matching.places import matchable_rows, nearest_in_images, nearest_in_images_by_cells
from visloc.matching.verify import Model, verified_matches
from visloc.methods.placevote.index import RetrievalIndex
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

    @property
    def indexed(self) -> int:
        """Images searched, as of the last ``top`` (a cluster's shards follow the stored map)."""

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


def cell_count(cells: np.ndarray) -> int:
    """How many top-level cells the leaf words of ``cells`` (from :func:`word_cells`) span."""
    return int(cells.max()) + 1 if len(cells) else 0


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
        feature: LocalFeature,
        label: str = "shard 1/1",
    ) -> None:
        self._read = read
        self._feature = feature
        self.inverted = inverted
        self._feature_words = feature_words
        self._word_cell = cells
        self._n_cells = cell_count(cells)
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
        binary = self._feature.binary
        if query_cells is None:
            nearest = hamming.nearest_in_images if binary else nearest_in_images
            return nearest(query, [image.rows for image in images])
        by_cells = hamming.nearest_in_images_by_cells if binary else nearest_in_images_by_cells
        return by_cells(query, query_cells, images)

    def verify(
        self,
        query: np.ndarray,
        keypoints: np.ndarray,
        image_ids: list[int],
        options: VerificationOptions,
    ) -> list[ImageMatches]:
        """Mutual matches, then a two-view model (see :class:`ImageSearch`)."""
        ids = [int(i) for i in image_ids]
        stored = self._read(ids)
        strongest = options.features or None
        # The matching's cached rows, given back in feature order: the same values as
        # matchable_unit of the stored descriptors, without converting them again.
        grouped = self._matchable(ids, options.features)
        out = []
        for image_id, rows_of_image in zip(ids, grouped, strict=True):
            features = stored[image_id]
            rows, columns, inliers = verified_matches(
                keypoints,
                query[:strongest],
                features.keypoints,
                rows_of_image.in_feature_order(),
                ratio_squared=options.ratio_squared,
                model=options.model,
                threshold_px=options.threshold_px,
                binary=self._feature.binary,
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
        """Map images' matchable rows (their ``map_features`` strongest; 0: all) grouped by
        cell, from the LRU cache or computed now: only the images it misses are read."""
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
                rows = self._rows(features[image_id].descriptors[:strongest])
                found[key] = self._remember(key, group_by_cell(rows, cells, self._n_cells))
        return [found[key] for key in keys]

    def _rows(self, descriptors: np.ndarray) -> np.ndarray:
        """Stored descriptors as they are matched: packed bits for a binary feature, else
        quantized unit rows."""
        if self._feature.binary:
            return np.ascontiguousarray(descriptors, np.uint8)
        return matchable_rows(descriptors, self._feature.unit_rows)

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
