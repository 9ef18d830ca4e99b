"""How wrong a wrong answer is: whether the place it names is one edge of the map's place
graph from a true place ("adjacent": the right answer was one door away) or elsewhere.

A query's true places: the places of the images its truth list accepts, else its true place
(given, or the place whose centre is nearest its true pose), else the places of the map
images taken near its true pose."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from visloc.geometry.places import view_is_near
from visloc.io.layouts import Query
from visloc.store import MapData


@dataclass(frozen=True)
class PlaceGraph:
    """A map's places as the scoring needs them: each place's neighbours (one edge away) and
    each map image's place, by its name in the map and by its file name."""

    neighbours: dict[str, frozenset[str]]
    image_place: dict[str, str]
    #: Each posed map image's place and camera-to-world pose (for queries known by pose only).
    posed: tuple[tuple[str, np.ndarray], ...] = ()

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
        posed = tuple(
            (name[i.place_id], np.asarray(i.pose)) for i in map_data.images if i.pose is not None
        )
        return cls({k: frozenset(v) for k, v in linked.items()}, image_place, posed)

    def true_places(self, query: Query) -> frozenset[str]:
        """The places a right answer to ``query`` may name (the module docstring)."""
        if query.truth_images:
            known = query.truth_images & self.image_place.keys()
            return frozenset(self.image_place[n] for n in known)
        if query.truth_place is not None:
            return frozenset({query.truth_place})
        if query.pose is not None:
            return frozenset(p for p, pose in self.posed if view_is_near(query.pose, pose))
        return frozenset()

    def is_adjacent(self, place: str | None, query: Query) -> bool:
        """Whether ``place`` is a true place of ``query`` or one edge from one."""
        if place is None:
            return False
        truth = self.true_places(query)
        return place in truth or bool(self.neighbours.get(place, frozenset()) & truth)
