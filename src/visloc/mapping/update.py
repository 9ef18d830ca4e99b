"""Growing and shrinking a stored map: images (and places) added or removed in one
transaction, with every index that can follow them updated and the others dropped.

New images are described with the map's own feature settings. The default method's index is
updated without retraining its vocabulary (``map index --retrain`` retrains it); an index
that cannot follow added or removed images (the seed methods' Places, codebooks and
vocabularies are trained on the whole map) is removed in the same transaction, and the
summary says which, so it can be rebuilt with ``map index``.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from visloc.engine import Executor
from visloc.errors import DatasetError, IncompatibleMapError, NotFoundError
from visloc.features.options import FeatureSettings
from visloc.io.layouts import Dataset, PlaceSpec
from visloc.mapping.build import (
    ProgressCallback,
    extract_dataset,
    index_input_of,
    write_images,
)
from visloc.mapping.extract import in_world
from visloc.mapping.places import PlaceOptions, assign_places
from visloc.methods import methods
from visloc.methods.indexing import ARTEFACT_NAME, Artefact, IncrementalIndexer, Indexer
from visloc.store import MapData, MapStore


def _indexers() -> dict[str, Indexer[Any]]:
    """Every registered indexer by its artefact key."""
    return {s.indexer.key: s.indexer for s in methods().values() if s.indexer is not None}


def _follow(
    writer: Any,
    map_data: MapData,
    added: Any,
    removed: list[int],
) -> tuple[list[str], list[str]]:
    """Update the map's artefacts for added/removed images: (updated keys, dropped keys)."""
    updated, dropped = [], []
    known = _indexers()
    for key, name in sorted(map_data.artefacts):
        indexer = known.get(key)
        if name == ARTEFACT_NAME and isinstance(indexer, IncrementalIndexer):
            options, arrays = map_data.artefacts[(key, name)]
            kind: type[Artefact] = indexer.artefact
            artefact = kind.from_arrays(options, arrays)
            artefact = indexer.update(artefact, added, removed)
            writer.replace_artefact(key, name, artefact.options, artefact.to_arrays())
            updated.append(key)
        else:
            writer.remove_artefact(key, name)
            dropped.append(key)
    return updated, dropped


def add_images(
    store: MapStore,
    map_name: str | None,
    dataset: Dataset,
    executor: Executor,
    *,
    place: str | None = None,
    places: PlaceOptions | None = None,
    skip_bad_images: bool = False,
    progress: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Add a dataset's images to a stored map (into ``place`` when given, else into the places
    the layout or place policy gives them; new places are created). One transaction."""
    started = time.perf_counter()
    map_data = store.load_map(map_name, features="lazy")
    settings = FeatureSettings.from_dict(map_data.info.feature_options)
    taken = {i.name for i in map_data.images}
    clash = [r.name for r in dataset.images if r.name in taken]
    if clash:
        raise IncompatibleMapError(
            f"{len(clash)} images are in the map already (e.g. {clash[0]}): remove them first"
        )
    if dataset.needs_registration:
        raise DatasetError("images added to a map need their poses (or no depth)")
    if place is not None:
        dataset = dataclasses.replace(
            dataset,
            images=[dataclasses.replace(r, place=place) for r in dataset.images],
            places=[PlaceSpec(place)],
            edges=[],
        )
    kept, skipped = extract_dataset(dataset, settings, executor, skip_bad_images, None, progress)
    kept = [in_world(e, e.record.pose) for e in kept]
    if place is None:
        dataset = assign_places(
            dataclasses.replace(dataset, images=[e.record for e in kept]),
            places or PlaceOptions(),
        )
        kept = [dataclasses.replace(e, record=r) for e, r in zip(kept, dataset.images, strict=True)]
    existing = {p.name: p.id for p in map_data.places}
    first = 1 + max((i.sequence_index for i in map_data.images), default=-1)
    with store.extend_map(map_data.info.name) as writer:
        place_ids = dict(existing)
        new_places = [p for p in dataset.places if p.name not in existing]
        for spec in new_places:
            place_ids[spec.name] = writer.add_place(spec.name, spec.description, spec.attributes)
        for a, b, weight in dataset.edges:
            if a in place_ids and b in place_ids and (a not in existing or b not in existing):
                writer.add_edge(place_ids[a], place_ids[b], weight)
        image_ids = write_images(writer, kept, place_ids, settings, first)
        added = index_input_of(map_data.info.name, image_ids, kept, settings)
        updated, dropped = _follow(writer, map_data, added, [])
    return {
        "map": map_data.info.name,
        "added_images": len(image_ids),
        "added_places": [p.name for p in new_places],
        "skipped": skipped,
        "indexes_updated": updated,
        "indexes_dropped": dropped,
        "seconds": round(time.perf_counter() - started, 3),
    }


def remove_images(
    store: MapStore,
    map_name: str | None,
    *,
    images: list[str] | None = None,
    places: list[str] | None = None,
) -> dict[str, Any]:
    """Remove images (by name) and whole places (with their images and edges) from a map, in
    one transaction; indexes follow or are dropped."""
    map_data = store.load_map(map_name, features="none")
    by_name = {i.name: i for i in map_data.images}
    place_by_name = {p.name: p for p in map_data.places}
    unknown = [n for n in images or [] if n not in by_name]
    unknown += [p for p in places or [] if p not in place_by_name]
    if unknown:
        raise NotFoundError(f"map {map_data.info.name!r} has no image or place {unknown[0]!r}")
    doomed_places = {place_by_name[p].id for p in places or []}
    doomed = {by_name[n].id for n in images or []}
    doomed |= {i.id for i in map_data.images if i.place_id in doomed_places}
    if len(doomed) == len(map_data.images):
        raise DatasetError("that would remove every image of the map: delete the map instead")
    with store.extend_map(map_data.info.name) as writer:
        writer.remove_images(sorted(doomed))
        for place_id in sorted(doomed_places):
            writer.remove_place(place_id)
        updated, dropped = _follow(writer, map_data, None, sorted(doomed))
    return {
        "map": map_data.info.name,
        "removed_images": len(doomed),
        "removed_places": sorted(places or []),
        "indexes_updated": updated,
        "indexes_dropped": dropped,
    }
