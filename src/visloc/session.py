"""One map session: the path every entry point takes to answer a query.

Open a store, load a map (its features read on demand through a bounded cache), configure and
prepare a method's localizer once per (method, settings), decode an upload within that
method's image caps, locate, close. The Python API (:class:`visloc.api.Map`), ``visloc
locate`` (:mod:`visloc.actions.locate`), the service's workers
(:mod:`visloc.service.worker`), ``visloc track`` (:func:`visloc.tracking.open_tracker` over
a session) and the evaluations (``eval queries``, ``eval track``) all go through it, so a
query is decoded, capped and answered the same way wherever it comes from.
"""

from __future__ import annotations

from typing import Any, Literal, Self

import numpy as np

from visloc.errors import ImageError, OptionError
from visloc.io.images import ImageOptions, decode_query, read_image_bytes
from visloc.methods import DEFAULT_METHOD, Localizer, configure
from visloc.methods.registry import ConfiguredMethod
from visloc.store import MapData, MapStore
from visloc.types import Camera, Localization, Query

__all__ = ["MapSession", "Query"]


class MapSession:
    """A stored map open for queries (see the module docstring). Use as a context manager."""

    def __init__(
        self,
        db: str,
        name: str | None = None,
        *,
        cache_mb: int = 256,
        features: Literal["all", "lazy", "none"] = "lazy",
        indexes: bool = True,
        settings: list[str] | None = None,
        data: MapData | None = None,
    ) -> None:
        self.db = db
        self._cache_bytes = cache_mb * 2**20
        self._features = features
        self._indexes = indexes
        #: Settings every localizer of this session gets (a service's --set), before a
        #: query's own.
        self.settings = list(settings or [])
        #: By (method, its options' repr): the options are frozen dataclasses of values.
        self._localizers: dict[tuple[str, str], Localizer[Any]] = {}
        self._store = MapStore.open(db)
        try:
            self.data: MapData = self._load(name) if data is None else data
        except BaseException:
            self._store.close()
            raise

    @classmethod
    def open(
        cls,
        db: str,
        name: str | None = None,
        *,
        cache_mb: int = 256,
        features: Literal["all", "lazy", "none"] = "lazy",
        indexes: bool = True,
        settings: list[str] | None = None,
    ) -> Self:
        """Open a map (the only one in ``db``, a SQLite path or a database URL, when ``name``
        is None). ``cache_mb``: MiB of map features kept in memory (an LRU over the store);
        ``features``: read them on demand ("lazy"), all at once ("all") or never ("none": no
        localization); ``indexes``: read the methods' stored indexes; ``settings``: ``--set``
        assignments every localizer of this session starts from."""
        return cls(
            db, name, cache_mb=cache_mb, features=features, indexes=indexes, settings=settings
        )

    @classmethod
    def over(cls, map_data: MapData) -> Self:
        """A session over a map already loaded (or made in memory from one, as a study's
        variant), in the store it came from."""
        return cls(map_data.source, map_data.info.name, data=map_data)

    @property
    def store(self) -> MapStore:
        """The open store (for updates that go with this session)."""
        return self._store

    @property
    def name(self) -> str:
        """The map's name."""
        return self.data.info.name

    def _load(self, name: str | None) -> MapData:
        return self._store.load_map(
            name, features=self._features, cache_bytes=self._cache_bytes, artefacts=self._indexes
        )

    def reload(self) -> None:
        """Read the map again (after it changed) and forget the prepared localizers."""
        self.close_localizers()
        self.data = self._load(self.name)

    def localizer(
        self,
        method: str = DEFAULT_METHOD,
        settings: list[str] | None = None,
        config: dict[str, Any] | None = None,
    ) -> Localizer[Any]:
        """The prepared localizer of a method with these settings (made once)."""
        return self.prepare(configure(method, [*self.settings, *(settings or [])], config))

    def prepare(self, configured: ConfiguredMethod[Any]) -> Localizer[Any]:
        """The localizer of a configured method, prepared on this map once (by its options)."""
        key = (configured.name, repr(configured.options))
        if key not in self._localizers:
            localizer = configured.create()
            try:
                localizer.prepare(self.data)
            except BaseException:
                localizer.close()
                raise
            self._localizers[key] = localizer
        return self._localizers[key]

    def release(self, localizer: Localizer[Any]) -> None:
        """Close one prepared localizer (made again on next use): what it holds is freed."""
        for key, held in list(self._localizers.items()):
            if held is localizer:
                del self._localizers[key]
                held.close()

    def decode(
        self, data: bytes, localizer: Localizer[Any], *, name: str, focal: float | None = None
    ) -> tuple[np.ndarray, Camera | None]:
        """An encoded query as RGB and its camera, within the localizer's image caps."""
        # Every localizer is a FeatureLocalizer, whose settings carry the image caps.
        options: ImageOptions = localizer.settings.image  # type: ignore[attr-defined]
        return decode_query(data, name=name, options=options, focal=focal)

    def locate(
        self,
        image: Query,
        *,
        method: str = DEFAULT_METHOD,
        settings: list[str] | None = None,
        config: dict[str, Any] | None = None,
        focal: float | None = None,
        camera: Camera | None = None,
        name: str | None = None,
    ) -> Localization:
        """Where was this image taken? ``image`` is an RGB uint8 array (with an optional
        ``camera``), a file path, or encoded bytes (decoded within the method's limits;
        ``focal`` in pixels of the image as sent, else its EXIF)."""
        localizer = self.localizer(method, settings, config)
        rgb, found = self.frame(image, localizer, focal=focal, name=name)
        return localizer.locate(rgb, camera or found)

    def frame(
        self,
        image: Query,
        localizer: Localizer[Any],
        *,
        focal: float | None = None,
        name: str | None = None,
    ) -> tuple[np.ndarray, Camera | None]:
        """A query as RGB uint8 and its camera where the upload tells it (EXIF, ``focal``):
        an array is checked, a path read, bytes decoded within the localizer's image caps."""
        if isinstance(image, np.ndarray):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise OptionError(
                    f"an RGB uint8 image (H, W, 3) is needed, got {image.dtype} {image.shape}"
                )
            if image.size == 0:
                raise ImageError(f"an empty image ({image.shape[0]}x{image.shape[1]} pixels)")
            return image, None
        data = image if isinstance(image, bytes) else read_image_bytes(image)
        label = name or ("image" if isinstance(image, bytes) else str(image))
        return self.decode(data, localizer, name=label, focal=focal)

    def close_localizers(self) -> None:
        """Release the prepared localizers (they are made again on next use)."""
        for localizer in self._localizers.values():
            localizer.close()
        self._localizers.clear()

    def close(self) -> None:
        """Release the localizers and the database."""
        self.close_localizers()
        self._store.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
