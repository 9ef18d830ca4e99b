"""visloc as a library: the objects the CLI uses, without its parsing.

    import visloc.api as visloc

    visloc.build("data/rooms", "map.db", name="rooms")          # a folder per place
    with visloc.Map.open("map.db", "rooms") as rooms:
        for place in rooms.places:
            print(place.name, len(rooms.images_of(place.name)))
        answer = rooms.locate("photo.jpg")                       # or an RGB uint8 array
        print(answer.status, answer.place, answer.view and answer.view.image)
        rooms.add("data/more", place="room-3")                   # the index follows
        rooms.index("hierarchical")                              # another method's index
        tracker = rooms.tracker()                                # a stream, frame by frame
        for k, frame in enumerate(frames):
            print(tracker.update(frame, timestamp=k).status)     # localized, ambiguous, ...

Settings are the ``section.field=value`` strings of ``--set`` (or a mapping like a
``--config`` file); answers are :class:`visloc.types.Localization`, whose ``to_dict()`` is
the JSON of ``visloc locate --json``.
"""

from __future__ import annotations

from contextlib import closing
from pathlib import Path
from typing import Any

from visloc.actions.maps import build_summary, plan_build
from visloc.engine import create_executor
from visloc.errors import OptionError
from visloc.io.layouts import get_reader
from visloc.mapping.build import BuildSummary
from visloc.session import MapSession
from visloc.store.records import StoredImage, StoredPlace
from visloc.tracking import Tracker, open_tracker

__all__ = ["Map", "build"]


def build(
    data: str | Path,
    db: str,
    *,
    layout: str = "folders",
    name: str | None = None,
    method: str | None = None,
    settings: list[str] | None = None,
    config: dict[str, Any] | None = None,
    replace: bool = False,
    executor: str = "local",
    workers: int = 0,
) -> BuildSummary:
    """Build a map from a dataset folder into ``db`` (a SQLite path or SQLAlchemy URL) in one
    transaction, with the default method's index and ``method``'s when given."""
    plan = plan_build(layout, method=method, overrides=settings, config=config)
    return build_summary(
        Path(data), db, plan, name=name, replace=replace, executor=executor, workers=workers
    )


class Map(MapSession):
    """A stored map, open for localization and updates: a :class:`~visloc.session.MapSession`
    (features read from the store on demand through a cache of ``cache_mb``, localizers
    prepared on first use) that can also add, remove and index."""

    @property
    def places(self) -> list[StoredPlace]:
        """Every place (node) of the map."""
        return list(self.data.places)

    @property
    def images(self) -> list[StoredImage]:
        """Every map image (name, place id, pose where known, ...)."""
        return list(self.data.images)

    def tracker(self, settings: list[str] | None = None) -> Tracker:
        """A tracker for a stream of frames over this map (:mod:`visloc.tracking`); its
        ``update(frame, timestamp=...)`` answers each frame from the belief so far. It tracks
        the map as it is now: open another after :meth:`add` or :meth:`remove`."""
        return open_tracker(self, settings)

    def images_of(self, place: str) -> list[StoredImage]:
        """The images of one place, by its name."""
        ids = [p.id for p in self.data.places if p.name == place]
        if not ids:
            raise OptionError(f"map {self.name!r} has no place {place!r}")
        return [i for i in self.data.images if i.place_id == ids[0]]

    def add(
        self,
        data: str | Path,
        *,
        layout: str = "folders",
        place: str | None = None,
        settings: list[str] | None = None,
        workers: int = 0,
    ) -> dict[str, Any]:
        """Add a dataset's images (into ``place`` when given) in one transaction; the map's
        indexes follow without retraining. What was done, as JSON types."""
        from visloc.mapping.update import add_images

        plan = plan_build(layout, overrides=settings, default_index=False)
        dataset = get_reader(plan.layout).read(Path(data), plan.layout_options)
        with closing(create_executor("local", workers)) as pool:
            done = add_images(
                self.store, self.name, dataset, pool, place=place, places=plan.options.places
            )
        self.reload()
        return done

    def remove(
        self, *, images: list[str] | None = None, places: list[str] | None = None
    ) -> dict[str, Any]:
        """Remove images or places (by name) in one transaction; the indexes follow."""
        from visloc.mapping.update import remove_images

        if not images and not places:
            raise OptionError("say what to remove: images=[...] or places=[...]")
        done = remove_images(self.store, self.name, images=images or [], places=places or [])
        self.reload()
        return done

    def index(
        self, method: str, *, settings: list[str] | None = None, replace: bool = False
    ) -> dict[str, Any]:
        """Compute and store a method's index on this map (``map index``)."""
        from visloc.actions.maps import index_request
        from visloc.mapping.index import index_map

        done = index_map(
            self.store, self.name, index_request(method, settings or []), replace=replace
        )
        self.reload()
        return done
