"""MapStore: open a database by path or URL, write maps in one transaction, read them back."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Literal

import numpy as np
from sqlalchemy import Connection, Engine, insert, select
from sqlalchemy import exc as sa_exc

from visloc import __version__
from visloc.errors import (
    DatabaseError,
    DatabaseUnavailableError,
    IncompatibleMapError,
    NotFoundError,
)
from visloc.store import schema
from visloc.store.arrays import decode_array
from visloc.store.engine import connect, driver_reason, sqlite_bytes
from visloc.store.queries import array_bytes, features_of, map_info_of
from visloc.store.records import (
    FeatureCache,
    MapData,
    StoredImage,
    StoredPlace,
    pose_array,
)
from visloc.store.writer import (
    FREED_SHARE,
    MapWriter,
    delete_artefacts,
    delete_map,
    now,
    refuse_existing,
)
from visloc.types import Features, MapInfo

#: Bytes of per-image features a lazily loaded map keeps in memory by default.
DEFAULT_CACHE_BYTES = 256 * 1024 * 1024

#: A write transaction whose deletions left at least this share of a SQLite file free (a map
#: replaced, deleted, or an index rebuilt) is followed by :meth:`MapStore.compact`.
COMPACT_SHARE = 0.1

_log = logging.getLogger(__name__)


class MapStore:
    """The map database. Open with :meth:`open`; use as a context manager to dispose of it."""

    def __init__(self, engine: Engine, description: str, url: str = "") -> None:
        self.engine = engine
        self.description = description
        #: The URL it was opened with (a SQLite path made absolute): another process (a
        #: cluster's shard) opens the same database with it.
        self.url = url

    # -- opening ---------------------------------------------------------------------------

    @classmethod
    def open(cls, target: str, *, create: bool = False) -> MapStore:
        """Open the database at a SQLite path or SQLAlchemy URL.

        With ``create`` the tables are made where missing; without it a SQLite file that does
        not exist is a :class:`NotFoundError`. Unparseable URLs, unknown drivers and servers
        that do not answer are :class:`DatabaseError`; a database written by another schema
        version is :class:`IncompatibleMapError`.
        """
        engine, shown, url = connect(target, create=create)
        store = cls(engine, shown, url)
        try:
            store._initialise(create)
        except sa_exc.DBAPIError as exc:
            engine.dispose()
            raise DatabaseError(f"cannot use database {shown}: {driver_reason(exc)}") from exc
        except BaseException:
            engine.dispose()
            raise
        return store

    @contextmanager
    def _transaction(self) -> Iterator[Connection]:
        """One write transaction; the database refusing it (read-only, disk full, the server
        gone) is a :class:`DatabaseError`, and nothing of it lands. A committed transaction
        that freed much of a SQLite file is followed by :meth:`compact`."""
        try:
            with self.engine.connect() as conn:
                try:
                    with conn.begin():
                        yield conn
                    freed = conn.info.get(FREED_SHARE, 0.0)
                finally:
                    conn.info.pop(FREED_SHARE, None)
        except sa_exc.DBAPIError as exc:
            reason = driver_reason(exc)
            raise DatabaseError(f"cannot write to {self.description}: {reason}") from exc
        if freed >= COMPACT_SHARE:
            try:
                self.compact()
            except DatabaseError as exc:
                _log.warning("%s; the maps in it are intact", exc)

    @contextmanager
    def _reading(self) -> Iterator[Connection]:
        """A connection to read with; the server gone mid-work (stopped, restarting, out of
        reach) is a :class:`DatabaseUnavailableError`."""
        try:
            with self.engine.connect() as conn:
                yield conn
        except (sa_exc.OperationalError, sa_exc.InterfaceError) as exc:
            raise DatabaseUnavailableError(
                f"database {self.description} is not answering: {driver_reason(exc)}"
            ) from exc

    def compact(self) -> tuple[int, int] | None:
        """Rewrite a SQLite file in table order (``VACUUM``) and empty its write-ahead log:
        each image's features become contiguous again, and freed space goes back to the disk.
        The file's bytes before and after; None for a server database (it vacuums its own).
        A file it cannot compact now (busy, no room for the copy ``VACUUM`` writes) is a
        :class:`DatabaseError` and stays as it was: ``VACUUM`` is atomic."""
        if self.engine.dialect.name != "sqlite":
            return None
        try:
            with self.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
                before = sqlite_bytes(conn)
                conn.exec_driver_sql("VACUUM")
                conn.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
                return before, sqlite_bytes(conn)
        except sa_exc.DBAPIError as exc:
            reason = driver_reason(exc)
            raise DatabaseError(f"could not compact {self.description}: {reason}") from exc

    def _initialise(self, create: bool) -> None:
        with self.engine.begin() as conn:
            if create:
                schema.metadata.create_all(conn)
            if not self.engine.dialect.has_table(conn, schema.settings.name):
                raise IncompatibleMapError(f"{self.description} is not a visloc map database")
            version = conn.execute(
                select(schema.settings.c.value).where(schema.settings.c.key == "schema_version")
            ).scalar_one_or_none()
            if version is None:
                conn.execute(
                    insert(schema.settings).values(
                        key="schema_version", value=str(schema.SCHEMA_VERSION)
                    )
                )
            elif int(version) != schema.SCHEMA_VERSION:
                raise IncompatibleMapError(
                    f"{self.description} was written with map schema {version}; this visloc "
                    f"({__version__}) reads schema {schema.SCHEMA_VERSION}: rebuild the map"
                )

    def close(self) -> None:
        """Release all connections."""
        self.engine.dispose()

    def __enter__(self) -> MapStore:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- writing ---------------------------------------------------------------------------

    @contextmanager
    def write_map(
        self,
        name: str,
        *,
        layout: str,
        source: str,
        feature_options: dict[str, Any],
        replace: bool = False,
    ) -> Iterator[MapWriter]:
        """Write a map in one transaction: all of it lands, or none of it (a crash included).

        An existing map of that name is an error unless ``replace``; then the old map is removed
        in the same transaction, so readers see the old map or the new one, never a mixture.
        """
        with self._transaction() as conn:
            existing = refuse_existing(conn, name, replace, self.description)
            if existing is not None:
                delete_map(conn, existing)
            map_id = conn.execute(
                insert(schema.maps).values(
                    name=name,
                    layout=layout,
                    source=source,
                    created_at=now(),
                    visloc_version=__version__,
                    feature_options=json.dumps(feature_options, sort_keys=True),
                    summary="{}",
                )
            ).inserted_primary_key[0]  # type: ignore[index]  # one row inserted
            yield MapWriter(conn, map_id)

    @contextmanager
    def extend_map(self, name: str | None) -> Iterator[MapWriter]:
        """Add rows to an existing map (and replace its artefacts) in one transaction."""
        with self._transaction() as conn:
            yield MapWriter(conn, self._map_id(conn, name))

    def check_new_map(self, name: str, *, replace: bool = False) -> None:
        """Fail early, before a long build, when ``name`` is taken and may not be replaced."""
        with self._reading() as conn:
            refuse_existing(conn, name, replace, self.description)

    def write_artefact(
        self,
        map_name: str | None,
        key: str,
        name: str,
        options: dict[str, Any],
        arrays: dict[str, np.ndarray],
        *,
        replace: bool = False,
    ) -> None:
        """Store one artefact on an existing map in one transaction (an old one of that key and
        name is an error unless ``replace``; then it goes in the same transaction)."""
        with self._transaction() as conn:
            map_id = self._map_id(conn, map_name)
            existing = conn.execute(
                select(schema.artefacts.c.id).where(
                    (schema.artefacts.c.map_id == map_id)
                    & (schema.artefacts.c.method == key)
                    & (schema.artefacts.c.name == name)
                )
            ).scalar_one_or_none()
            if existing is not None:
                if not replace:
                    raise IncompatibleMapError(
                        f"the map already has a {key} index (use --replace to rebuild it)"
                    )
                delete_artefacts(conn, [existing])
            MapWriter(conn, map_id).add_artefact(key, name, options, arrays)

    def delete_map(self, name: str) -> None:
        """Remove a map and everything it owns."""
        with self._transaction() as conn:
            map_id = self._map_id(conn, name)
            delete_map(conn, map_id)

    # -- reading ---------------------------------------------------------------------------

    def list_maps(self) -> list[MapInfo]:
        """Every map in the database, oldest first."""
        with self._reading() as conn:
            rows = conn.execute(select(schema.maps).order_by(schema.maps.c.id)).mappings().all()
            return [map_info_of(conn, row) for row in rows]

    def map_info(self, name: str | None = None) -> MapInfo:
        """The named map, or the only map when no name is given."""
        with self._reading() as conn:
            map_id = self._map_id(conn, name)
            row = conn.execute(select(schema.maps).where(schema.maps.c.id == map_id)).mappings()
            return map_info_of(conn, row.one())

    def load_map(
        self,
        name: str | None = None,
        *,
        features: Literal["all", "lazy", "none"] = "all",
        cache_bytes: int = DEFAULT_CACHE_BYTES,
        artefacts: bool = True,
    ) -> MapData:
        """A map: places, edges, images, artefacts (unless not wanted) and the images'
        features — every one in memory (``all``), read on demand through a bounded cache
        (``lazy``), or none."""
        with self._reading() as conn:
            map_id = self._map_id(conn, name)
            info_row = conn.execute(select(schema.maps).where(schema.maps.c.id == map_id))
            info = map_info_of(conn, info_row.mappings().one())
            place_rows = conn.execute(
                select(schema.places)
                .where(schema.places.c.map_id == map_id)
                .order_by(schema.places.c.id)
            ).mappings()
            places = [
                StoredPlace(r["id"], r["name"], r["description"], json.loads(r["attributes"]))
                for r in place_rows
            ]
            edge_rows = conn.execute(
                select(schema.edges.c.source_id, schema.edges.c.target_id, schema.edges.c.weight)
                .where(schema.edges.c.map_id == map_id)
                .order_by(schema.edges.c.id)
            )
            edge_list = [(int(a), int(b), float(w)) for a, b, w in edge_rows]
            image_rows = conn.execute(
                select(schema.images)
                .where(schema.images.c.map_id == map_id)
                .order_by(schema.images.c.sequence_index, schema.images.c.id)
            ).mappings()
            image_list = [
                StoredImage(
                    id=r["id"],
                    place_id=r["place_id"],
                    name=r["name"],
                    path=r["path"],
                    sequence_index=r["sequence_index"],
                    width=r["width"],
                    height=r["height"],
                    n_features=r["n_features"],
                    pose=pose_array(r["pose"], (4, 4)),
                    intrinsics=pose_array(r["intrinsics"], (3, 3)),
                )
                for r in image_rows
            ]
            data = MapData(info, places, edge_list, image_list, source=self.url)
            if artefacts:
                data.artefacts = self._load_artefacts(conn, map_id)
            if features == "all":
                data.features = self._load_features(conn, map_id)
            elif features == "lazy":
                data.features = FeatureCache(
                    [i.id for i in image_list], self.read_features, cache_bytes
                )
            return data

    def _load_artefacts(
        self, conn: Connection, map_id: int, prefix: str = ""
    ) -> dict[tuple[str, str], tuple[dict[str, Any], dict[str, np.ndarray]]]:
        rows = (
            conn.execute(select(schema.artefacts).where(schema.artefacts.c.map_id == map_id))
            .mappings()
            .all()
        )
        arrays: dict[int, dict[str, np.ndarray]] = {row["id"]: {} for row in rows}
        if rows:
            table = schema.artefact_arrays
            wanted: Any = table.c.artefact_id.in_(list(arrays))
            if prefix:
                wanted = wanted & table.c.name.startswith(prefix, autoescape=True)
            for a in conn.execute(select(table).where(wanted)).mappings():
                spec = {"dtype": a["dtype"], "shape": json.loads(a["shape"])}
                arrays[a["artefact_id"]][a["name"]] = decode_array(a["data"], spec)
        return {
            (row["method"], row["name"]): (json.loads(row["options"]), arrays[row["id"]])
            for row in rows
        }

    def _load_features(self, conn: Connection, map_id: int) -> dict[int, Features]:
        rows = conn.execute(
            select(schema.features)
            .join(schema.images, schema.images.c.id == schema.features.c.image_id)
            .where(schema.images.c.map_id == map_id)
        ).mappings()
        return {row["image_id"]: features_of(row) for row in rows}

    def read_features(self, image_ids: list[int]) -> dict[int, Features]:
        """The stored features of some images (of any map), by image id, in one query."""
        loaded: dict[int, Features] = {}
        with self._reading() as conn:
            for start in range(0, len(image_ids), 500):
                chunk = image_ids[start : start + 500]
                rows = conn.execute(
                    select(schema.features).where(schema.features.c.image_id.in_(chunk))
                ).mappings()
                loaded.update({row["image_id"]: features_of(row) for row in rows})
        missing = [i for i in image_ids if i not in loaded]
        if missing:
            raise NotFoundError(f"image {missing[0]} has no stored features (removed?)")
        return loaded

    def load_artefact(
        self, map_name: str | None, method: str, name: str, *, prefix: str = ""
    ) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
        """A method artefact's options and arrays (those whose names start with ``prefix``),
        or None where the map has none by that name."""
        with self._reading() as conn:
            found = self._load_artefacts(conn, self._map_id(conn, map_name), prefix)
            return found.get((method, name))

    def stored_bytes(self, name: str | None = None) -> dict[str, int]:
        """Bytes of array data a map holds: its feature blobs, and each method's artefacts."""
        with self._reading() as conn:
            map_id = self._map_id(conn, name)
            return array_bytes(conn, map_id)

    def _map_id(self, conn: Connection, name: str | None) -> int:
        rows = conn.execute(select(schema.maps.c.id, schema.maps.c.name)).all()
        if name is None:
            if len(rows) == 1:
                return int(rows[0][0])
            if not rows:
                raise NotFoundError(f"{self.description} holds no map yet")
            names = ", ".join(r[1] for r in rows)
            raise NotFoundError(
                f"{self.description} holds several maps ({names}): pick one with --map"
            )
        for map_id, map_name in rows:
            if map_name == name:
                return int(map_id)
        names = ", ".join(r[1] for r in rows) or "none"
        raise NotFoundError(f"no map named {name!r} in {self.description} (maps: {names})")
