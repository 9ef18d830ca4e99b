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

Settings are the ``section.field=value`` strings of ``--set`` (or a mapping like a
``--config`` file); answers are :class:`visloc.types.Localization`, whose ``to_dict()`` is
the JSON of ``visloc locate --json``.
"""

from __future__ import annotations

from contextlib import closing
from pathlib import Path
from typing import Any

import numpy as np

from visloc.actions.maps import plan_build
from visloc.config import ImageOptions
from visloc.engine import create_executor
from visloc.errors import OptionError
from visloc.io.images import decode_query, read_image_bytes
from visloc.io.layouts import get_reader
from visloc.mapping.build import BuildSummary, build_map
from visloc.methods import DEFAULT_METHOD, Localizer, configure
from visloc.store import MapData, MapStore
from visloc.store.records import StoredImage, StoredPlace
from visloc.types import Camera, Localization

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
    dataset = get_reader(plan.layout).read(Path(data), plan.layout_options)
    with (
        closing(create_executor(executor, workers)) as pool,
        MapStore.open(db, create=True) as store,
    ):
        return build_map(
            dataset,
            store,
            pool,
            name=name or Path(data).resolve().name,
            options=plan.options,
            replace=replace,
            indexes=plan.indexes,
        )


class Map:
    """A stored map, open for localization and updates. Per-image features are read from the
    store on demand through a cache of ``cache_mb``; localizers are prepared on first use."""

    def __init__(self, db: str, name: str | None = None, *, cache_mb: int = 256) -> None:
        self.db = db
        self._cache_bytes = cache_mb * 2**20
        self._store = MapStore.open(db)
        self._localizers: dict[tuple[str, tuple[str, ...]], Localizer] = {}
        try:
            self.data: MapData = self._load(name)
        except BaseException:
            self._store.close()
            raise

    @classmethod
    def open(cls, db: str, name: str | None = None, *, cache_mb: int = 256) -> Map:
        """Open a map (the only one in ``db`` when ``name`` is None)."""
        return cls(db, name, cache_mb=cache_mb)

    def _load(self, name: str | None) -> MapData:
        return self._store.load_map(name, features="lazy", cache_bytes=self._cache_bytes)

    @property
    def name(self) -> str:
        """The map's name."""
        return self.data.info.name

    @property
    def places(self) -> list[StoredPlace]:
        """Every place (node) of the map."""
        return list(self.data.places)

    @property
    def images(self) -> list[StoredImage]:
        """Every map image (name, place id, pose where known, ...)."""
        return list(self.data.images)

    def images_of(self, place: str) -> list[StoredImage]:
        """The images of one place, by its name."""
        ids = [p.id for p in self.data.places if p.name == place]
        if not ids:
            raise OptionError(f"map {self.name!r} has no place {place!r}")
        return [i for i in self.data.images if i.place_id == ids[0]]

    def localizer(
        self, method: str = DEFAULT_METHOD, settings: list[str] | None = None
    ) -> Localizer:
        """The prepared localizer of a method with these settings (made once)."""
        key = (method, tuple(settings or ()))
        if key not in self._localizers:
            localizer = configure(method, list(key[1])).create()
            localizer.prepare(self.data)
            self._localizers[key] = localizer
        return self._localizers[key]

    def locate(
        self,
        image: np.ndarray | str | Path | bytes,
        *,
        method: str = DEFAULT_METHOD,
        settings: list[str] | None = None,
        focal: float | None = None,
        camera: Camera | None = None,
    ) -> Localization:
        """Where was this image taken? ``image`` is an RGB uint8 array (with an optional
        ``camera``), a file path, or encoded bytes (decoded within the map's limits; ``focal``
        in pixels, else its EXIF)."""
        localizer = self.localizer(method, settings)
        if isinstance(image, np.ndarray):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise OptionError(
                    f"an RGB uint8 image (H, W, 3) is needed, got {image.dtype} {image.shape}"
                )
            return localizer.locate(image, camera)
        data = image if isinstance(image, bytes) else read_image_bytes(image)
        options: ImageOptions = localizer.settings.image  # type: ignore[attr-defined]
        name = "image" if isinstance(image, bytes) else str(image)
        rgb, decoded_camera = decode_query(data, name=name, options=options, focal=focal)
        return localizer.locate(rgb, camera or decoded_camera)

    def _changed(self) -> None:
        self.close_localizers()
        self.data = self._load(self.name)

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
                self._store, self.name, dataset, pool, place=place, places=plan.options.places
            )
        self._changed()
        return done

    def remove(
        self, *, images: list[str] | None = None, places: list[str] | None = None
    ) -> dict[str, Any]:
        """Remove images or places (by name) in one transaction; the indexes follow."""
        from visloc.mapping.update import remove_images

        if not images and not places:
            raise OptionError("say what to remove: images=[...] or places=[...]")
        done = remove_images(self._store, self.name, images=images or [], places=places or [])
        self._changed()
        return done

    def index(
        self, method: str, *, settings: list[str] | None = None, replace: bool = False
    ) -> dict[str, Any]:
        """Compute and store a method's index on this map (``map index``)."""
        from visloc.actions.maps import index_request
        from visloc.mapping.index import index_map

        done = index_map(
            self._store, self.name, index_request(method, settings or []), replace=replace
        )
        self._changed()
        return done

    def close_localizers(self) -> None:
        """Release the prepared localizers (they are made again on next use)."""
        for localizer in self._localizers.values():
            localizer.close()
        self._localizers.clear()

    def close(self) -> None:
        """Release the localizers and the database."""
        self.close_localizers()
        self._store.close()

    def __enter__(self) -> Map:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
