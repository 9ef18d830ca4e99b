"""MapStore: open a database by path or URL, write maps in one transaction, read them back."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine, create_engine, event, func, insert, select
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import make_url

from visloc import __version__
from visloc.errors import DatabaseError, IncompatibleMapError, NotFoundError
from visloc.store import schema
from visloc.store.arrays import decode_array, encode_array
from visloc.types import Features, MapInfo

_FEATURE_BLOBS = ("keypoints", "descriptors", "points3d", "colours")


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


@dataclass
class MapData:
    """A whole map in memory: what a Localizer prepares from."""

    info: MapInfo
    places: list[StoredPlace]
    edges: list[tuple[int, int, float]]
    images: list[StoredImage]
    features: dict[int, Features] = field(default_factory=dict)
    #: (method, name) -> (options, arrays) of every artefact stored with the map.
    artefacts: dict[tuple[str, str], tuple[dict[str, Any], dict[str, np.ndarray]]] = field(
        default_factory=dict
    )

    def place_name(self, place_id: int) -> str:
        """Name of the place with this id."""
        return self._place_names[place_id]

    def __post_init__(self) -> None:
        self._place_names = {p.id: p.name for p in self.places}


def database_url(target: str) -> str:
    """A SQLAlchemy URL from a ``--db`` value: a URL as it is, anything else a SQLite path."""
    if "://" in target:
        return target
    return f"sqlite:///{Path(target).expanduser().resolve()}"


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _describe(url: str) -> str:
    try:
        return make_url(url).render_as_string(hide_password=True)
    except (sa_exc.ArgumentError, ValueError):
        return url


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.close()


def _pose_bytes(matrix: np.ndarray | None, shape: tuple[int, int]) -> bytes | None:
    if matrix is None:
        return None
    matrix = np.asarray(matrix, dtype="<f8")
    if matrix.shape != shape:
        raise ValueError(f"expected a {shape} matrix, got {matrix.shape}")
    return matrix.tobytes()


def _pose_array(data: bytes | None, shape: tuple[int, int]) -> np.ndarray | None:
    if data is None:
        return None
    return decode_array(data, {"dtype": "<f8", "shape": list(shape)})


class MapStore:
    """The map database. Open with :meth:`open`; use as a context manager to dispose of it."""

    def __init__(self, engine: Engine, description: str) -> None:
        self.engine = engine
        self.description = description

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
        shown = _describe(url)
        try:
            parsed = make_url(url)
        except (sa_exc.ArgumentError, ValueError) as exc:
            raise DatabaseError(f"not a database URL: {shown}") from exc
        if parsed.get_backend_name() == "sqlite":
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
        store = cls(engine, shown)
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
        with self.engine.connect() as conn, conn.begin():
            existing = _refuse_existing(conn, name, replace, self.description)
            if existing is not None:
                _delete_map(conn, existing)
            map_id = conn.execute(
                insert(schema.maps).values(
                    name=name,
                    layout=layout,
                    source=source,
                    created_at=_now(),
                    visloc_version=__version__,
                    feature_options=json.dumps(feature_options, sort_keys=True),
                    summary="{}",
                )
            ).inserted_primary_key[0]
            yield MapWriter(conn, map_id)

    def check_new_map(self, name: str, *, replace: bool = False) -> None:
        """Fail early, before a long build, when ``name`` is taken and may not be replaced."""
        with self.engine.connect() as conn:
            _refuse_existing(conn, name, replace, self.description)

    def delete_map(self, name: str) -> None:
        """Remove a map and everything it owns."""
        with self.engine.begin() as conn:
            map_id = self._map_id(conn, name)
            _delete_map(conn, map_id)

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

    def load_map(self, name: str | None = None, *, with_features: bool = True) -> MapData:
        """A whole map: places, edges, images and (by default) every image's features."""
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
                    pose=_pose_array(r["pose"], (4, 4)),
                    intrinsics=_pose_array(r["intrinsics"], (3, 3)),
                )
                for r in image_rows
            ]
            data = MapData(info, places, edge_list, image_list)
            if with_features:
                data.features = self._load_features(conn, map_id)
                data.artefacts = self._load_artefacts(conn, map_id)
            return data

    def _load_artefacts(
        self, conn: Connection, map_id: int
    ) -> dict[tuple[str, str], tuple[dict[str, Any], dict[str, np.ndarray]]]:
        rows = (
            conn.execute(select(schema.artefacts).where(schema.artefacts.c.map_id == map_id))
            .mappings()
            .all()
        )
        arrays: dict[int, dict[str, np.ndarray]] = {row["id"]: {} for row in rows}
        if rows:
            for a in conn.execute(
                select(schema.artefact_arrays).where(
                    schema.artefact_arrays.c.artefact_id.in_(list(arrays))
                )
            ).mappings():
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
        loaded: dict[int, Features] = {}
        for row in rows:
            layout = json.loads(row["layout"])
            arrays = {
                column: decode_array(row[column], layout[column])
                for column in _FEATURE_BLOBS
                if row[column] is not None
            }
            loaded[row["image_id"]] = Features(**arrays)
        return loaded

    def load_artefact(
        self, map_name: str | None, method: str, name: str
    ) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
        """A method artefact's options and arrays, or None where the map has none by that name."""
        with self.engine.connect() as conn:
            return self._load_artefacts(conn, self._map_id(conn, map_name)).get((method, name))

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


class MapWriter:
    """Adds rows to the map being written; handed out by :meth:`MapStore.write_map`."""

    def __init__(self, conn: Connection, map_id: int) -> None:
        self.conn = conn
        self.map_id = map_id

    def add_place(self, name: str, description: str = "", attributes: dict | None = None) -> int:
        """Insert a place; returns its id."""
        return int(
            self.conn.execute(
                insert(schema.places).values(
                    map_id=self.map_id,
                    name=name,
                    description=description,
                    attributes=json.dumps(attributes or {}, sort_keys=True),
                )
            ).inserted_primary_key[0]
        )

    def add_edge(self, source_id: int, target_id: int, weight: float = 1.0) -> None:
        """Join two places."""
        self.conn.execute(
            insert(schema.edges).values(
                map_id=self.map_id, source_id=source_id, target_id=target_id, weight=weight
            )
        )

    def add_image(
        self,
        *,
        place_id: int,
        name: str,
        path: str,
        content_hash: str,
        sequence_index: int,
        width: int,
        height: int,
        extractor: str,
        features: Features,
        pose: np.ndarray | None = None,
        intrinsics: np.ndarray | None = None,
    ) -> int:
        """Insert an image and its feature blob; returns the image id."""
        image_id = int(
            self.conn.execute(
                insert(schema.images).values(
                    map_id=self.map_id,
                    place_id=place_id,
                    name=name,
                    path=path,
                    content_hash=content_hash,
                    sequence_index=sequence_index,
                    width=width,
                    height=height,
                    n_features=len(features),
                    extractor=extractor,
                    pose=_pose_bytes(pose, (4, 4)),
                    intrinsics=_pose_bytes(intrinsics, (3, 3)),
                )
            ).inserted_primary_key[0]
        )
        blobs: dict[str, bytes | None] = {}
        layout: dict[str, Any] = {}
        for column in _FEATURE_BLOBS:
            array = getattr(features, column)
            if array is None:
                blobs[column] = None
            else:
                blobs[column], layout[column] = encode_array(array)
        self.conn.execute(
            insert(schema.features).values(image_id=image_id, layout=json.dumps(layout), **blobs)
        )
        return image_id

    def add_artefact(
        self, method: str, name: str, options: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> int:
        """Store a method artefact (vocabulary, codebook...) with the options that made it."""
        artefact_id = int(
            self.conn.execute(
                insert(schema.artefacts).values(
                    map_id=self.map_id,
                    method=method,
                    name=name,
                    options=json.dumps(options, sort_keys=True),
                    created_at=_now(),
                )
            ).inserted_primary_key[0]
        )
        for array_name, array in arrays.items():
            data, spec = encode_array(array)
            self.conn.execute(
                insert(schema.artefact_arrays).values(
                    artefact_id=artefact_id,
                    name=array_name,
                    dtype=spec["dtype"],
                    shape=json.dumps(spec["shape"]),
                    data=data,
                )
            )
        return artefact_id

    def set_summary(self, summary: dict[str, Any]) -> None:
        """Record the build summary on the map row."""
        self.conn.execute(
            schema.maps.update()
            .where(schema.maps.c.id == self.map_id)
            .values(summary=json.dumps(summary, sort_keys=True))
        )


def _refuse_existing(conn: Connection, name: str, replace: bool, description: str) -> int | None:
    """The id of the map called ``name`` (None if none); an error when it may not be replaced."""
    existing = conn.execute(
        select(schema.maps.c.id).where(schema.maps.c.name == name)
    ).scalar_one_or_none()
    if existing is not None and not replace:
        raise IncompatibleMapError(
            f"a map named {name!r} already exists in {description} "
            "(use --replace to rebuild it, or --name for another)"
        )
    return existing


def _delete_map(conn: Connection, map_id: int) -> None:
    image_ids = select(schema.images.c.id).where(schema.images.c.map_id == map_id)
    artefact_ids = select(schema.artefacts.c.id).where(schema.artefacts.c.map_id == map_id)
    conn.execute(
        schema.artefact_arrays.delete().where(
            schema.artefact_arrays.c.artefact_id.in_(artefact_ids)
        )
    )
    conn.execute(schema.artefacts.delete().where(schema.artefacts.c.map_id == map_id))
    conn.execute(schema.features.delete().where(schema.features.c.image_id.in_(image_ids)))
    for table in (schema.images, schema.edges, schema.places):
        conn.execute(table.delete().where(table.c.map_id == map_id))
    conn.execute(schema.maps.delete().where(schema.maps.c.id == map_id))
