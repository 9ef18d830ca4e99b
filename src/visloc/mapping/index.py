"""index_map: run a method's indexer on a stored map and store its artefact, atomically."""

from __future__ import annotations

import time
from typing import Any

from visloc.features.options import FeatureSettings
from visloc.mapping.build import IndexRequest
from visloc.mapping.overlap import OverlapOptions, index_edges, wants_edges
from visloc.methods.indexing import ARTEFACT_NAME, IndexImage, IndexInput, ProgressCallback
from visloc.methods.placevote.index import RetrievalIndex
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


def found_edges(
    map_data: MapData, artefact: Any, options: OverlapOptions | None = None
) -> tuple[list[tuple[int, int, float]], dict[str, Any]]:
    """For a map without edges being given the default's index: the edges found by overlap
    and capture order (:mod:`visloc.mapping.overlap`), as place ids, and how they were found
    (``edges_by``); none for another index or a map with edges."""
    options = options or OverlapOptions()
    if not isinstance(artefact, RetrievalIndex) or not wants_edges(options, bool(map_data.edges)):
        return [], {}
    places = [p.name for p in map_data.places]
    found = index_edges(artefact.inverted, index_input(map_data), places, options)
    ids = [p.id for p in map_data.places]
    edges = [(ids[a], ids[b], w) for a, b, w in found.edges]
    return edges, {"edges_by": found.counts(found.edges)}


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
    edges, edges_by = found_edges(map_data, artefact)
    if not edges:
        store.write_artefact(
            map_data.info.name,
            request.indexer.key,
            ARTEFACT_NAME,
            artefact.options,
            arrays,
            replace=replace,
        )
    else:  # the index and the neighbours found with it, in one transaction
        with store.extend_map(map_data.info.name) as writer:
            writer.replace_artefact(request.indexer.key, ARTEFACT_NAME, artefact.options, arrays)
            for edge in edges:
                writer.add_edge(*edge)
    return edges_by | {
        "map": map_data.info.name,
        "method": request.method,
        "index": request.indexer.key,
        "images": len(map_data.images),
        "bytes": int(sum(a.nbytes for a in arrays.values())),
        "seconds": round(time.perf_counter() - started, 3),
    }
