"""What a method's build-time index is made of: the Indexer protocol (``map build --method``
and ``map index`` run it), its input (a map's images and their features, read on demand),
the typed Artefact it returns (stored as raw arrays with the options that made it), a
method's own places, and reading an artefact back."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, Self, TypeVar, runtime_checkable

import numpy as np

from visloc.engine.executor import LocalExecutor
from visloc.errors import IncompatibleMapError
from visloc.features.options import FeatureSettings
from visloc.io.layouts import Dataset, PlaceSpec
from visloc.methods.base import OptionsT
from visloc.store import MapData
from visloc.types import Features

ProgressCallback = Callable[[int, int], None]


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


@dataclass(frozen=True)
class PlaceLabels:
    """A method's own places for a new map, which the build applies: image k (in the
    dataset's order) is in place ``names[labels[k]]``, described by ``places``."""

    labels: np.ndarray
    names: list[str]
    places: list[PlaceSpec]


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
    ) -> PlaceLabels | None:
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
        # A is any class with from_arrays (a TypeVar over classes cannot be bound by the
        # Artefact protocol here): the registry checks it, not the type.
        return kind.from_arrays(options, arrays)  # type: ignore[attr-defined]
    except (KeyError, TypeError, ValueError) as exc:
        raise IncompatibleMapError(
            f"map {map_data.info.name!r} holds a {key} index this visloc cannot read ({exc}): "
            f"run 'visloc map index --map {map_data.info.name} --method {method} --replace'"
        ) from exc
