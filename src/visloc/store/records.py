"""What the store hands out: places, images and whole maps, with their arrays."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from visloc.store.arrays import decode_array
from visloc.types import Features, MapInfo


@dataclass(frozen=True)
class StoredPlace:
    """A place (node) as stored."""

    id: int
    name: str
    description: str
    attributes: dict[str, Any]


@dataclass(frozen=True)
class StoredImage:
    """An image row as stored (features are loaded separately)."""

    id: int
    place_id: int
    name: str
    path: str
    sequence_index: int
    width: int
    height: int
    n_features: int
    pose: np.ndarray | None
    intrinsics: np.ndarray | None


class FeatureCache(Mapping[int, Features]):
    """Per-image features read from the store when first asked for, kept in an LRU cache
    bounded in bytes (so memory does not grow with the map)."""

    def __init__(
        self,
        image_ids: Iterable[int],
        load: Callable[[list[int]], dict[int, Features]],
        max_bytes: int,
    ) -> None:
        self._ids = list(image_ids)
        self._known = set(self._ids)
        self._load = load
        self.max_bytes = max(0, int(max_bytes))
        self._cache: OrderedDict[int, Features] = OrderedDict()
        self._lock = threading.Lock()
        self.bytes = 0
        self.hits = 0
        self.misses = 0

    def __getitem__(self, image_id: int) -> Features:
        return self.many([image_id])[image_id]

    def __iter__(self) -> Iterator[int]:
        return iter(self._ids)

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, image_id: object) -> bool:
        return image_id in self._known

    def many(self, image_ids: Iterable[int]) -> dict[int, Features]:
        """Features of several images; the ones not cached are read in one query."""
        wanted = list(dict.fromkeys(image_ids))
        unknown = [i for i in wanted if i not in self._known]
        if unknown:
            raise KeyError(unknown[0])
        found: dict[int, Features] = {}
        with self._lock:
            for image_id in wanted:
                if image_id in self._cache:
                    self._cache.move_to_end(image_id)
                    found[image_id] = self._cache[image_id]
            self.hits += len(found)
        missing = [i for i in wanted if i not in found]
        if missing:
            loaded = self._load(missing)
            with self._lock:
                self.misses += len(missing)
                for image_id, features in loaded.items():
                    found[image_id] = features
                    self._remember(image_id, features)
        return {i: found[i] for i in wanted}

    def _remember(self, image_id: int, features: Features) -> None:
        if image_id in self._cache or features.nbytes > self.max_bytes:
            return
        self._cache[image_id] = features
        self.bytes += features.nbytes
        while self.bytes > self.max_bytes and self._cache:
            _, dropped = self._cache.popitem(last=False)
            self.bytes -= dropped.nbytes

    def add(self, image_ids: Iterable[int]) -> None:
        """Images added to the map since (their features are read when asked for)."""
        for image_id in image_ids:
            if image_id not in self._known:
                self._ids.append(image_id)
                self._known.add(image_id)

    def stats(self) -> dict[str, int]:
        """Cache size and hit counts."""
        return {
            "images": len(self._cache),
            "bytes": self.bytes,
            "max_bytes": self.max_bytes,
            "hits": self.hits,
            "misses": self.misses,
        }


@dataclass
class MapData:
    """A map as a Localizer prepares from it: places, edges, images, artefacts, and the
    images' features — all held in memory, or read on demand through a :class:`FeatureCache`."""

    info: MapInfo
    places: list[StoredPlace]
    edges: list[tuple[int, int, float]]
    images: list[StoredImage]
    features: Mapping[int, Features] = field(default_factory=dict)
    #: (method, name) -> (options, arrays) of every artefact stored with the map.
    artefacts: dict[tuple[str, str], tuple[dict[str, Any], dict[str, np.ndarray]]] = field(
        default_factory=dict
    )
    #: The database URL it was read from ("" when built in memory).
    source: str = ""

    def place_name(self, place_id: int) -> str:
        """Name of the place with this id."""
        return self._place_names[place_id]

    def __post_init__(self) -> None:
        self._place_names = {p.id: p.name for p in self.places}

    def features_of(self, image_ids: Iterable[int]) -> dict[int, Features]:
        """Features of several images at once (one read where they come from the store)."""
        if isinstance(self.features, FeatureCache):
            return self.features.many(image_ids)
        return {i: self.features[i] for i in image_ids}


def pose_bytes(matrix: np.ndarray | None, shape: tuple[int, int]) -> bytes | None:
    if matrix is None:
        return None
    matrix = np.asarray(matrix, dtype="<f8")
    if matrix.shape != shape:
        raise ValueError(f"expected a {shape} matrix, got {matrix.shape}")
    return matrix.tobytes()


def pose_array(data: bytes | None, shape: tuple[int, int]) -> np.ndarray | None:
    if data is None:
        return None
    return decode_array(data, {"dtype": "<f8", "shape": list(shape)})
