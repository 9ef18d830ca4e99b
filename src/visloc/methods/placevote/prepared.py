"""What the default holds once it has prepared a map: one object, made by :func:`prepare_map`
and replaced whole when the map is prepared again (a query sees the old map or the new one,
never a mix)."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from visloc.errors import IncompatibleMapError
from visloc.features.registry import LocalFeature
from visloc.geometry.places import NEAR_METRES
from visloc.index.binary_tree import WordTree
from visloc.index.inverted_file import InvertedFile
from visloc.matching.places import MAX_REACH_PAIRS, place_reach
from visloc.methods.indexing import ARTEFACT_NAME, stored_artefact
from visloc.methods.placevote.index import KEY, RetrievalIndex
from visloc.methods.placevote.neighbourhood import Likeness, auto_hops, neighbour_likeness
from visloc.methods.placevote.options import VislocOptions
from visloc.methods.placevote.ray_shards import attach_shards
from visloc.methods.placevote.search import ImageSearch, Shard, VerificationOptions, word_cells
from visloc.store import MapData, MapStore
from visloc.store.records import StoredImage

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PreparedMap:
    """A map as the default searches it."""

    #: The map's images answered from: one shard here, or the shards on a cluster.
    search: ImageSearch
    tree: WordTree
    images: dict[int, StoredImage]
    n_indexed: int
    place_names: list[str]
    #: image id -> the place's number (its position in ``place_names``).
    place_of: dict[int, int]
    hops: int
    likeness: Likeness | None
    #: (P, P) which places lie within ``hops`` edges of each other (they do not compete).
    reach: sparse.csr_matrix
    #: Places clustered from poses: their centres and heading weight (a metric answer names
    #: the place by the same rule), else None.
    centres: np.ndarray | None
    heading_weight: float
    #: (2, 3) the lowest and highest corner of the box the map's camera positions span,
    #: widened by a near view's distance (None: no poses); a pose outside it names no place.
    bounds: np.ndarray | None
    has_points: bool
    #: ``voting.ratio_squared`` on the unit rows of the map's feature...
    voting_ratio: float
    #: ...and ``verification`` with its ratio on them.
    verification: VerificationOptions

    def knows(self, ids: np.ndarray) -> bool:
        """Whether every image id is one of the map as prepared."""
        return {int(i) for i in ids} <= self.images.keys()

    def is_current(self, ids: np.ndarray) -> bool:
        """Whether a shortlist comes from the map as prepared: its search indexes as many
        images and names only known ones (not so once shards were synced with a changed map,
        or return images this process has not seen)."""
        return self.search.indexed == self.n_indexed and self.knows(ids)


def reread(map_data: MapData) -> MapData:
    """The map's metadata read again from its store, its features shared with ``map_data``:
    what a localizer prepares anew once the map changed (attaching syncs shards that do not
    hold exactly the map's images)."""
    with MapStore.open(map_data.source) as store:
        fresh = store.load_map(map_data.info.name, features="none", artefacts=False)
    fresh.features = map_data.features
    return fresh


def prepare_map(
    map_data: MapData, options: VislocOptions, feature: LocalFeature, method: str
) -> PreparedMap:
    """Load the index (or attach to the map's shards on a cluster) and the map's graph."""
    images = {i.id: i for i in map_data.images}
    inverted: InvertedFile | None = None
    search: ImageSearch
    if options.executor.kind == "ray":
        tree, sharded = attach_shards(map_data, options)
        search, indexed = sharded, set(sharded.owner)
    else:
        index = stored_artefact(map_data, KEY, RetrievalIndex, method)
        inverted, tree = index.inverted, index.tree
        search = Shard(
            map_data.features_of,
            index.inverted,
            index.feature_words,
            word_cells(index),
            options.memory.matchable_cache_mb,
            feature=feature,
        )
        indexed = set(index.inverted.image_ids.tolist())
    if indexed - set(images):
        raise IncompatibleMapError(
            f"map {map_data.info.name!r}: its visloc index names images the map no longer "
            "has: run 'visloc map index --replace'"
        )
    number = {p.id: k for k, p in enumerate(map_data.places)}
    place_of = {i.id: number[i.place_id] for i in map_data.images}
    edges = [(number[a], number[b]) for a, b, _ in map_data.edges]
    hops, likeness = choose_hops(map_data, options, place_of, edges, len(number), inverted)
    reach, covered = place_reach(len(number), edges, hops, max_pairs=MAX_REACH_PAIRS)
    if covered < hops:
        _log.warning(
            "map %r: voting.hops=%d reaches more than %d place pairs; using %d hops",
            map_data.info.name,
            hops,
            MAX_REACH_PAIRS,
            covered,
        )
        hops = covered
    centres = [p.attributes.get("centre") for p in map_data.places]
    ratio = feature.row_ratio(options.verification.ratio_squared)
    return PreparedMap(
        search=search,
        tree=tree,
        images=images,
        n_indexed=len(indexed),
        place_names=[p.name for p in map_data.places],
        place_of=place_of,
        hops=hops,
        likeness=likeness,
        reach=reach,
        centres=np.array(centres, np.float64) if centres and None not in centres else None,
        heading_weight=(
            float(map_data.places[0].attributes.get("heading_weight", 1.0)) if centres else 1.0
        ),
        bounds=camera_bounds(map_data.images),
        has_points=search.has_points(),
        voting_ratio=feature.row_ratio(options.voting.ratio_squared),
        verification=dataclasses.replace(options.verification, ratio_squared=ratio),
    )


def camera_bounds(images: list[StoredImage]) -> np.ndarray | None:
    """The box of the posed images' camera positions widened by :data:`NEAR_METRES` on
    every side (the lowest and the highest corner), None where no image has a pose."""
    positions = np.array([i.pose[:3, 3] for i in images if i.pose is not None], np.float64)
    if not len(positions):
        return None
    return np.stack([positions.min(axis=0) - NEAR_METRES, positions.max(axis=0) + NEAR_METRES])


def choose_hops(
    map_data: MapData,
    options: VislocOptions,
    place_of: dict[int, int],
    edges: list[tuple[int, int]],
    n_places: int,
    inverted: InvertedFile | None,
) -> tuple[int, Likeness | None]:
    """``voting.hops``, or for -1 the radius chosen from the map, with how alike its images
    look by graph distance (None where it was not measured)."""
    hops = options.voting.hops
    if hops >= 0:
        return hops, None
    if not edges:
        return 0, None
    if inverted is None:
        inverted = stored_inverted_file(map_data)
    row_place = np.array([place_of[int(i)] for i in inverted.image_ids], np.int64)
    likeness = neighbour_likeness(row_place, edges, n_places, inverted.pair_similarity)
    factor = options.voting.neighbour_similarity
    return auto_hops(row_place, edges, n_places, likeness, factor=factor), likeness


def stored_inverted_file(map_data: MapData) -> InvertedFile:
    """The index's inverted file read on its own from the map's store (a front end of shards
    on a cluster holds only the tree)."""
    with MapStore.open(map_data.source) as store:
        found = store.load_artefact(map_data.info.name, KEY, ARTEFACT_NAME, prefix="inverted.")
    if found is None:
        raise IncompatibleMapError(
            f"map {map_data.info.name!r} has no visloc index: run 'visloc map index'"
        )
    return InvertedFile.from_arrays(found[1], "inverted.")
