"""MapStore: open a database by path or URL, write maps in one transaction, read them back."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import numpy as np
from sqlalchemy import Connection, Engine, create_engine, event, func, insert, select
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import make_url

from visloc import __version__
from visloc.errors import DatabaseError, IncompatibleMapError, NotFoundError
from visloc.store import schema
from visloc.store.arrays import decode_array
from visloc.store.records import (
    FeatureCache,
    MapData,
    StoredImage,
    StoredPlace,
    pose_array,
)
from visloc.store.writer import (
    FEATURE_BLOBS,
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


def database_url(target: str) -> str:
    """A SQLAlchemy URL from a ``--db`` value: a URL as it is, anything else a SQLite path."""
    if "://" in target:
        return target
    return f"sqlite:///{Path(target).expanduser().resolve()}"


def masked_url(url: str) -> str:
    """A database URL fit for an error or a log: its password, if any, as ``***`` — also in a
    URL SQLAlchemy cannot parse (``user:pw@host:notaport``)."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except (sa_exc.ArgumentError, ValueError):
        pass
    scheme, separator, rest = url.partition("://")
    if not separator:
        return url
    authority_end = len(rest.split("?", 1)[0])
    at = rest.rfind("@", 0, authority_end)
    if at < 0 or ":" not in rest[:at]:
        return url
    user = rest[:at].split(":", 1)[0]
    return f"{scheme}://{user}:***{rest[at:]}"


def has_password(target: str) -> bool:
    """Whether a ``--db`` value carries a password."""
    if "://" not in target:
        return False
    try:
        return make_url(target).password is not None
    except (sa_exc.ArgumentError, ValueError):
        return masked_url(target) != target


def _sqlite_bytes(conn: Connection) -> int:
    """The size of a SQLite database (its pages, the write-ahead log's included)."""
    pages = conn.exec_driver_sql("PRAGMA page_count").scalar_one()
    return int(pages) * int(conn.exec_driver_sql("PRAGMA page_size").scalar_one())


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.close()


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
        url = database_url(target)
        shown = masked_url(url)
        try:
            parsed = make_url(url)
        except (sa_exc.ArgumentError, ValueError) as exc:
            raise DatabaseError(f"not a database URL: {shown}") from exc
        # A SQLite URI ("file:...?mode=ro&uri=true") names its file in SQLite's own syntax.
        if parsed.get_backend_name() == "sqlite" and not parsed.query.get("uri"):
            path = Path(parsed.database or "")
            if not create and not path.is_file():
                raise NotFoundError(
                    f"no map database at {path} (build one with 'visloc map build')"
                )
            if create:
                path.parent.mkdir(parents=True, exist_ok=True)
        connect_args: dict[str, Any] = {}
        if parsed.get_backend_name() == "postgresql":
            connect_args["connect_timeout"] = 5
        try:
            engine = create_engine(parsed, connect_args=connect_args, pool_pre_ping=True)
        except (sa_exc.ArgumentError, sa_exc.NoSuchModuleError, ImportError) as exc:
            raise DatabaseError(f"unsupported database URL {shown}: {exc}") from exc
        if parsed.get_backend_name() == "sqlite":
            event.listen(engine, "connect", _sqlite_pragmas)
        store = cls(engine, shown, url)
        try:
            store._initialise(create)
        except sa_exc.DBAPIError as exc:
            engine.dispose()
            reason = str(exc.orig).strip().splitlines()[0] if exc.orig else str(exc)
            raise DatabaseError(f"cannot use database {shown}: {reason}") from exc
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
            reason = str(exc.orig).strip().splitlines()[0] if exc.orig else str(exc)
            raise DatabaseError(f"cannot write to {self.description}: {reason}") from exc
        if freed >= COMPACT_SHARE:
            try:
                self.compact()
            except DatabaseError as exc:
                _log.warning("%s; the maps in it are intact", exc)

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
                before = _sqlite_bytes(conn)
                conn.exec_driver_sql("VACUUM")
                conn.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
                return before, _sqlite_bytes(conn)
        except sa_exc.DBAPIError as exc:
            reason = str(exc.orig).strip().splitlines()[0] if exc.orig else str(exc)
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
            ).inserted_primary_key[0]
            yield MapWriter(conn, map_id)

    @contextmanager
    def extend_map(self, name: str | None) -> Iterator[MapWriter]:
        """Add rows to an existing map (and replace its artefacts) in one transaction."""
        with self._transaction() as conn:
            yield MapWriter(conn, self._map_id(conn, name))

    def check_new_map(self, name: str, *, replace: bool = False) -> None:
        """Fail early, before a long build, when ``name`` is taken and may not be replaced."""
        with self.engine.connect() as conn:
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
        with self.engine.connect() as conn:
            rows = conn.execute(select(schema.maps).order_by(schema.maps.c.id)).mappings().all()
            return [self._info(conn, row) for row in rows]

    def map_info(self, name: str | None = None) -> MapInfo:
        """The named map, or the only map when no name is given."""
        with self.engine.connect() as conn:
            map_id = self._map_id(conn, name)
            row = conn.execute(select(schema.maps).where(schema.maps.c.id == map_id)).mappings()
            return self._info(conn, row.one())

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
        with self.engine.connect() as conn:
            map_id = self._map_id(conn, name)
            info_row = conn.execute(select(schema.maps).where(schema.maps.c.id == map_id))
            info = self._info(conn, info_row.mappings().one())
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
            wanted = table.c.artefact_id.in_(list(arrays))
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
        return {row["image_id"]: _features_of(row) for row in rows}

    def read_features(self, image_ids: list[int]) -> dict[int, Features]:
        """The stored features of some images (of any map), by image id, in one query."""
        loaded: dict[int, Features] = {}
        with self.engine.connect() as conn:
            for start in range(0, len(image_ids), 500):
                chunk = image_ids[start : start + 500]
                rows = conn.execute(
                    select(schema.features).where(schema.features.c.image_id.in_(chunk))
                ).mappings()
                loaded.update({row["image_id"]: _features_of(row) for row in rows})
        missing = [i for i in image_ids if i not in loaded]
        if missing:
            raise NotFoundError(f"image {missing[0]} has no stored features (removed?)")
        return loaded

    def load_artefact(
        self, map_name: str | None, method: str, name: str, *, prefix: str = ""
    ) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
        """A method artefact's options and arrays (those whose names start with ``prefix``),
        or None where the map has none by that name."""
        with self.engine.connect() as conn:
            found = self._load_artefacts(conn, self._map_id(conn, map_name), prefix)
            return found.get((method, name))

    def stored_bytes(self, name: str | None = None) -> dict[str, int]:
        """Bytes of array data a map holds: its feature blobs, and each method's artefacts."""
        with self.engine.connect() as conn:
            map_id = self._map_id(conn, name)
            f = schema.features.c
            blob_sizes = [
                func.coalesce(func.sum(func.length(column)), 0)
                for column in (f.keypoints, f.descriptors, f.points3d, f.colours)
            ]
            keypoints, descriptors, points, colours = conn.execute(
                select(*blob_sizes)
                .select_from(schema.features.join(schema.images))
                .where(schema.images.c.map_id == map_id)
            ).one()
            sizes = {
                "keypoints": int(keypoints),
                "descriptors": int(descriptors),
                "points3d": int(points),
                "colours": int(colours),
            }
            per_method = conn.execute(
                select(
                    schema.artefacts.c.method,
                    func.coalesce(func.sum(func.length(schema.artefact_arrays.c.data)), 0),
                )
                .select_from(schema.artefacts.join(schema.artefact_arrays))
                .where(schema.artefacts.c.map_id == map_id)
                .group_by(schema.artefacts.c.method)
            ).all()
            sizes.update({f"artefacts:{method}": int(n) for method, n in per_method})
            return sizes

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

    def _info(self, conn: Connection, row: Any) -> MapInfo:
        map_id = row["id"]

        def count(table: Any) -> int:
            return int(
                conn.execute(
                    select(func.count()).select_from(table).where(table.c.map_id == map_id)
                ).scalar_one()
            )

        n_features = conn.execute(
            select(func.coalesce(func.sum(schema.images.c.n_features), 0)).where(
                schema.images.c.map_id == map_id
            )
        ).scalar_one()
        return MapInfo(
            id=map_id,
            name=row["name"],
            layout=row["layout"],
            n_places=count(schema.places),
            n_edges=count(schema.edges),
            n_images=count(schema.images),
            n_features=int(n_features),
            feature_options=json.loads(row["feature_options"]),
            created_at=row["created_at"],
            summary=json.loads(row["summary"]),
        )


def _features_of(row: Any) -> Features:
    layout = json.loads(row["layout"])
    arrays = {
        column: decode_array(row[column], layout[column])
        for column in FEATURE_BLOBS
        if row[column] is not None
    }
    return Features(**arrays)
