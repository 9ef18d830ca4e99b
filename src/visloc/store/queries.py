"""Read queries of the map database that are plain functions of a connection and a row."""

from __future__ import annotations

import json
from typing import Any

from sqlalchemy import Connection, func, select

from visloc.store import schema
from visloc.store.arrays import decode_array
from visloc.store.writer import FEATURE_BLOBS
from visloc.types import Features, MapInfo


def array_bytes(conn: Connection, map_id: int) -> dict[str, int]:
    """Bytes of array data a map holds: its feature blobs, and each method's artefacts."""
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


def map_info_of(conn: Connection, row: Any) -> MapInfo:
    """A map's row with its counts of places, edges, images and features."""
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


def features_of(row: Any) -> Features:
    """A features row as arrays (each blob decoded with its stored dtype and shape)."""
    layout = json.loads(row["layout"])
    arrays = {
        column: decode_array(row[column], layout[column])
        for column in FEATURE_BLOBS
        if row[column] is not None
    }
    return Features(**arrays)
