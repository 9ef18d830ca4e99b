"""index_map: run a method's indexer on a stored map and store its artefact, atomically."""

from __future__ import annotations

import time
from typing import Any

from visloc.features.options import FeatureSettings
from visloc.mapping.build import IndexRequest
from visloc.methods.indexing import ARTEFACT_NAME, IndexImage, IndexInput, ProgressCallback
from visloc.store import MapData, MapStore


def index_input(map_data: MapData) -> IndexInput:
    """What an indexer reads from a map held in memory (images in map order)."""
    return IndexInput(
        map_name=map_data.info.name,
        images=[
            IndexImage(i.id, i.name, i.path, map_data.place_name(i.place_id))
            for i in map_data.images
        ],
        features=map_data.features.__getitem__,
        settings=FeatureSettings.from_dict(map_data.info.feature_options),
    )


def compute_artefact(
    map_data: MapData, request: IndexRequest, progress: ProgressCallback | None = None
) -> Any:
    """A method's artefact for a map in memory, not stored (studies compare variants)."""
    return request.indexer.build(index_input(map_data), request.options, progress)


def index_map(
    store: MapStore,
    map_name: str | None,
    request: IndexRequest,
    *,
    replace: bool = False,
    progress: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Compute a method's artefact on a stored map and store it in one transaction; what was
    done, as plain JSON types."""
    started = time.perf_counter()
    map_data = store.load_map(map_name)
    if not replace and (request.indexer.key, ARTEFACT_NAME) in map_data.artefacts:
        from visloc.errors import IncompatibleMapError

        raise IncompatibleMapError(
            f"map {map_data.info.name!r} already has a {request.indexer.key} index "
            "(use --replace to rebuild it)"
        )
    artefact = compute_artefact(map_data, request, progress)
    arrays = artefact.to_arrays()
    store.write_artefact(
        map_data.info.name,
        request.indexer.key,
        ARTEFACT_NAME,
        artefact.options,
        arrays,
        replace=replace,
    )
    return {
        "map": map_data.info.name,
        "method": request.method,
        "index": request.indexer.key,
        "images": len(map_data.images),
        "bytes": int(sum(a.nbytes for a in arrays.values())),
        "seconds": round(time.perf_counter() - started, 3),
    }
