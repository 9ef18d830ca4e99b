"""Writing inside a transaction: the rows of a map, and removing them again."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import Connection, insert, select

from visloc.errors import IncompatibleMapError
from visloc.store import schema
from visloc.store.arrays import encode_array
from visloc.store.records import pose_bytes
from visloc.types import Features

#: The per-image feature arrays, one blob column each.
FEATURE_BLOBS = ("keypoints", "descriptors", "points3d", "colours")


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


class MapWriter:
    """Adds rows to the map being written; handed out by :meth:`MapStore.write_map`."""

    def __init__(self, conn: Connection, map_id: int) -> None:
        self.conn = conn
        self.map_id = map_id

    def add_place(
        self, name: str, description: str = "", attributes: dict[str, Any] | None = None
    ) -> int:
        """Insert a place; returns its id."""
        return int(
            self.conn.execute(
                insert(schema.places).values(
                    map_id=self.map_id,
                    name=name,
                    description=description,
                    attributes=json.dumps(attributes or {}, sort_keys=True),
                )
            ).inserted_primary_key[0]  # type: ignore[index]  # one row inserted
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
                    pose=pose_bytes(pose, (4, 4)),
                    intrinsics=pose_bytes(intrinsics, (3, 3)),
                )
            ).inserted_primary_key[0]  # type: ignore[index]  # one row inserted
        )
        blobs: dict[str, bytes | None] = {}
        layout: dict[str, Any] = {}
        for column in FEATURE_BLOBS:
            array = getattr(features, column)
            if array is None:
                blobs[column] = None
            else:
                blobs[column], layout[column] = encode_array(array)
        self.conn.execute(
            insert(schema.features).values(image_id=image_id, layout=json.dumps(layout), **blobs)
        )
        return image_id

    def replace_artefact(
        self, method: str, name: str, options: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> int:
        """Store an artefact in place of the one of that method and name, if any."""
        self.remove_artefact(method, name)
        return self.add_artefact(method, name, options, arrays)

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
                    created_at=now(),
                )
            ).inserted_primary_key[0]  # type: ignore[index]  # one row inserted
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

    def remove_images(self, image_ids: list[int]) -> None:
        """Delete images (of this map) and their features."""
        delete_images(self.conn, [int(i) for i in image_ids])

    def remove_place(self, place_id: int) -> None:
        """Delete a place, its images and the edges that touch it."""
        images = select(schema.images.c.id).where(schema.images.c.place_id == place_id)
        delete_images(self.conn, [int(i) for i in self.conn.execute(images).scalars()])
        self.conn.execute(
            schema.edges.delete().where(
                (schema.edges.c.source_id == place_id) | (schema.edges.c.target_id == place_id)
            )
        )
        self.conn.execute(schema.places.delete().where(schema.places.c.id == place_id))

    def remove_artefact(self, method: str, name: str) -> None:
        """Delete an artefact of this map, if it has one."""
        found = select(schema.artefacts.c.id).where(
            (schema.artefacts.c.map_id == self.map_id)
            & (schema.artefacts.c.method == method)
            & (schema.artefacts.c.name == name)
        )
        delete_artefacts(self.conn, [int(i) for i in self.conn.execute(found).scalars()])

    def set_summary(self, summary: dict[str, Any]) -> None:
        """Record the build summary on the map row."""
        self.conn.execute(
            schema.maps.update()
            .where(schema.maps.c.id == self.map_id)
            .values(summary=json.dumps(summary, sort_keys=True))
        )


def refuse_existing(conn: Connection, name: str, replace: bool, description: str) -> int | None:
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


#: ``Connection.info`` key: the largest share of a SQLite file a transaction's deletions left
#: free (read by the store after commit, see ``MapStore._transaction``).
FREED_SHARE = "visloc_freed_share"


def note_freed(conn: Connection) -> None:
    """On SQLite, remember how much of the file is free after a deletion in this transaction.

    SQLite reuses freed pages for whatever the transaction writes next in the order its free
    list holds them, scattered over the file: a map written over a replaced one reads back
    about 3x slower from a cold page cache (docs/benchmarks.md), so the store compacts the
    file after such a transaction."""
    if conn.dialect.name != "sqlite":
        return
    free = conn.exec_driver_sql("PRAGMA freelist_count").scalar_one()
    pages = conn.exec_driver_sql("PRAGMA page_count").scalar_one()
    share = free / pages if pages else 0.0
    conn.info[FREED_SHARE] = max(conn.info.get(FREED_SHARE, 0.0), share)


def delete_artefacts(conn: Connection, artefact_ids: Any) -> None:
    """Remove artefacts (a list of ids or a select of them) with their arrays."""
    conn.execute(
        schema.artefact_arrays.delete().where(
            schema.artefact_arrays.c.artefact_id.in_(artefact_ids)
        )
    )
    conn.execute(schema.artefacts.delete().where(schema.artefacts.c.id.in_(artefact_ids)))
    note_freed(conn)


def delete_images(conn: Connection, image_ids: Any) -> None:
    """Remove images (a list of ids or a select of them) with their features."""
    conn.execute(schema.features.delete().where(schema.features.c.image_id.in_(image_ids)))
    conn.execute(schema.images.delete().where(schema.images.c.id.in_(image_ids)))
    note_freed(conn)


def delete_map(conn: Connection, map_id: int) -> None:
    """Remove a map and every row it owns."""
    image_ids = select(schema.images.c.id).where(schema.images.c.map_id == map_id)
    delete_artefacts(conn, select(schema.artefacts.c.id).where(schema.artefacts.c.map_id == map_id))
    conn.execute(schema.features.delete().where(schema.features.c.image_id.in_(image_ids)))
    for table in (schema.images, schema.edges, schema.places):
        conn.execute(table.delete().where(table.c.map_id == map_id))
    conn.execute(schema.maps.delete().where(schema.maps.c.id == map_id))
    note_freed(conn)
