"""How wrong a wrong answer is: whether the place it names is one edge of the map's place
graph from a true place ("adjacent": the right answer was one door away) or elsewhere.

A query's true places: the places of the images its truth list accepts, else its true place
(given, or the place whose centre is nearest its true pose), else the places of the map
images taken near its true pose."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from visloc.geometry.places import views_near
from visloc.io.layouts import Query
from visloc.store import MapData


@dataclass(frozen=True)
class PlaceGraph:
    """A map's places as the scoring needs them: each place's neighbours (one edge away) and
    each map image's place, by its name in the map and by its file name."""

    neighbours: dict[str, frozenset[str]]
    image_place: dict[str, str]
    #: Each posed map image's place and its (N, 4, 4) camera-to-world poses (for queries known
    #: by their pose only).
    posed_places: tuple[str, ...] = ()
    posed: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))

    @classmethod
    def of(cls, map_data: MapData) -> PlaceGraph:
        """The place graph of a map (its stored edges)."""
        name = {p.id: p.name for p in map_data.places}
        linked: dict[str, set[str]] = {n: set() for n in name.values()}
        for a, b, _ in map_data.edges:
            linked[name[a]].add(name[b])
            linked[name[b]].add(name[a])
        image_place: dict[str, str] = {}
        for image in map_data.images:
            image_place[image.name] = name[image.place_id]
            image_place.setdefault(Path(image.name).name, name[image.place_id])
        posed = [i for i in map_data.images if i.pose is not None]
        return cls(
            {k: frozenset(v) for k, v in linked.items()},
            image_place,
            tuple(name[i.place_id] for i in posed),
            np.array([i.pose for i in posed], np.float64).reshape(-1, 4, 4),
        )

    def true_places(self, query: Query) -> frozenset[str]:
        """The places a right answer to ``query`` may name (the module docstring)."""
        if query.truth_images:
            known = query.truth_images & self.image_place.keys()
            return frozenset(self.image_place[n] for n in known)
        if query.truth_place is not None:
            return frozenset({query.truth_place})
        if query.pose is not None and len(self.posed):
            near = views_near(np.asarray(query.pose, np.float64), self.posed)
            return frozenset(self.posed_places[k] for k in np.flatnonzero(near))
        return frozenset()

    def is_adjacent(self, place: str | None, query: Query) -> bool:
        """Whether ``place`` is a true place of ``query`` or one edge from one."""
        return self.adjacent_to(place, self.true_places(query))

    def adjacent_to(self, place: str | None, truth: frozenset[str]) -> bool:
        """Whether ``place`` is one of the places ``truth`` or one edge from one."""
        if place is None:
            return False
        return place in truth or bool(self.neighbours.get(place, frozenset()) & truth)
