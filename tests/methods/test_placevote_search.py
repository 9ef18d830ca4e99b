"""The default pipeline's image search: the shard partition, and several shards asked as one
(in this process) answering exactly as one shard over the whole map."""

import numpy as np
import pytest

from tests.synthetic import random_homography, textured_scene, warped_view, write_places
from visloc.actions import maps
from visloc.engine import LocalExecutor
from visloc.features import extract_features
from visloc.features.options import FeatureSettings
from visloc.features.registry import local_feature
from visloc.features.sift import rootsift
from visloc.index.binary_tree import BinaryVocabularyTree, tree_rows
from visloc.io.layouts import read_dataset
from visloc.mapping.build import BuildOptions, ExtractorChoice, IndexRequest, build_map
from visloc.matching.places import matchable_rows, nearest_in_images
from visloc.methods import get_method
from visloc.methods.placevote.index import KEY, RetrievalIndex
from visloc.methods.placevote.search import Shard, VerificationOptions, word_cells
from visloc.methods.placevote.sharding import ShardSet, StoredShard, call_directly, partition
from visloc.store import MapStore


def test_partition_balances_features_in_id_order_and_keeps_earlier_images():
    ids = np.array([5, 1, 3, 2, 4])
    counts = np.array([10, 100, 30, 40, 50])
    # In id order: 1 (100) -> 0; 2 (40) -> 1; 3 (30) -> 1 (70); 4 (50) -> 1 (120); 5 -> 0.
    assert partition(ids, counts, 2).tolist() == [0, 0, 1, 1, 1]
    grown = partition(np.append(ids, 6), np.append(counts, 7), 2)
    assert grown[:5].tolist() == [0, 0, 1, 1, 1] and grown[5] == 0  # 110 < 120
    assert partition(ids, counts, 1).tolist() == [0] * 5


def _rooms(tmp_path, extractor: str = "sift"):
    """A stored map of 4 generated rooms (3 views each) with its image index."""
    write_places(tmp_path / "data", n_places=4, views=3)
    db = str(tmp_path / "m.db")
    indexer = get_method("visloc").indexer
    with MapStore.open(db, create=True) as store, LocalExecutor(2) as ex:
        build_map(
            read_dataset("folders", tmp_path / "data"),
            store,
            ex,
            name="rooms",
            options=BuildOptions(features=ExtractorChoice(extractor)),
            indexes=[IndexRequest(indexer, indexer.options)],
        )
    return db


def _whole_map_shard(store):
    """One shard over the whole stored map, its index and the map."""
    map_data = store.load_map(features="lazy")
    index = RetrievalIndex.from_arrays(*map_data.artefacts[(KEY, "index")])
    whole = Shard(
        map_data.features_of,
        index.inverted,
        index.feature_words,
        word_cells(index),
        64,
        feature=local_feature(map_data.info.feature_options["extractor"]),
    )
    return whole, index, map_data


def _query_of_room(map_data, room: int):
    scene = textured_scene(100 + room)
    settings = FeatureSettings.from_dict(map_data.info.feature_options)
    features = extract_features(
        warped_view(scene, random_homography(5, scene.shape[:2], 1.5)),
        settings,
    )
    feature = local_feature(settings.extractor)
    return features, feature.unit_rows(features.descriptors, 1.0)


@pytest.mark.parametrize("extractor", ["sift", "orb-teblid"])
def test_stored_shards_asked_as_one_answer_as_the_whole_map(tmp_path, extractor):
    """Exact in any shard: a binary feature's Hamming distances too (matched on its packed
    bits; the tree descends on its unit rows)."""
    db = _rooms(tmp_path, extractor)
    store = MapStore.open(db)
    whole, index, map_data = _whole_map_shard(store)
    shards = [StoredShard(db, "rooms", k, 3, cache_mb=64) for k in range(3)]
    owned = [s.owned() for s in shards]
    assert sorted(np.concatenate(owned).tolist()) == sorted(i.id for i in map_data.images)
    together = ShardSet(3, call_directly(shards), owned)

    features, unit = _query_of_room(map_data, 1)
    feature = local_feature(extractor)
    query = features.descriptors if feature.binary else unit  # what is matched
    descended = tree_rows(index.tree, features.descriptors, feature.unit_rows)  # a tree of bits
    assert isinstance(index.tree, BinaryVocabularyTree) == feature.binary
    words = index.tree.assign(descended)
    for k in (1, 5, 12):
        a, b = whole.top(words, k), together.top(words, k)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    ids = whole.top(words, 12)[0]
    np.testing.assert_array_equal(
        whole.nearest(query, ids, None), together.nearest(query, ids, None)
    )
    cells = index.tree.top_cells(descended, 2)
    np.testing.assert_array_equal(
        whole.nearest(query, ids, cells), together.nearest(query, ids, cells)
    )
    chosen = [int(i) for i in ids[:4]]
    for a, b in zip(
        whole.verify(query, features.keypoints, chosen, VerificationOptions()),
        together.verify(query, features.keypoints, chosen, VerificationOptions()),
        strict=True,
    ):
        assert a.image_id == b.image_id
        np.testing.assert_array_equal(a.query_rows, b.query_rows)
        np.testing.assert_array_equal(a.inliers, b.inliers)
    assert together.has_points() is False
    stats = together.stats()
    assert [s["shard"] for s in stats] == ["1/3", "2/3", "3/3"]
    assert sum(s["images"] for s in stats) == 12 and all(s["queries"] == 3 for s in stats)
    store.close()


def test_a_stored_shard_regroups_its_cache_when_the_vocabulary_is_retrained(tmp_path):
    db = _rooms(tmp_path)
    shard = StoredShard(db, "rooms", 0, 1, cache_mb=64)
    with MapStore.open(db) as store:
        _, index, map_data = _whole_map_shard(store)
    _, query = _query_of_room(map_data, 2)
    ids = np.sort(shard.owned())
    shard.nearest(query, ids, index.tree.top_cells(query, 2))  # every image cached, grouped
    # A vocabulary of another size: other words, other cells.
    maps.index(db, "rooms", "visloc", replace=True, overrides=["max_branching=4"])
    assert shard.sync() == {"images": 12, "loaded": 0, "dropped": 0}
    with MapStore.open(db) as store:
        fresh, retrained, _ = _whole_map_shard(store)
        cells = retrained.tree.top_cells(query, 2)
        assert len(retrained.tree.top) != len(index.tree.top)
        np.testing.assert_array_equal(
            shard.nearest(query, ids, cells), fresh.nearest(query, ids, cells)
        )


def test_a_query_is_shared_once_for_its_matching_and_its_verification(tmp_path):
    db = _rooms(tmp_path)
    shards = [StoredShard(db, "rooms", k, 2, cache_mb=64) for k in range(2)]
    shared = []

    def share(value):
        shared.append(value)
        return value

    together = ShardSet(2, call_directly(shards), [s.owned() for s in shards], share=share)
    with MapStore.open(db) as store:
        _, index, map_data = _whole_map_shard(store)
    features, query = _query_of_room(map_data, 3)
    ids = np.sort(np.concatenate([s.owned() for s in shards]))
    for _ in range(2):  # matching, then verification, and the same query asked again
        together.nearest(query, ids, index.tree.top_cells(query, 2))
        together.verify(query, features.keypoints, [int(i) for i in ids[:3]], VerificationOptions())
    assert sum(value is query for value in shared) == 1
    other = query.copy()
    together.nearest(other, ids, None)
    assert sum(value is other for value in shared) == 1


def test_place_matching_and_verification_keep_only_the_strongest_features_asked(tmp_path):
    db = _rooms(tmp_path)
    store = MapStore.open(db)
    whole, index, map_data = _whole_map_shard(store)
    features, query = _query_of_room(map_data, 2)
    ids = whole.top(index.tree.assign(query), 12)[0]
    stored = map_data.features_of([int(i) for i in ids])
    strongest = 60
    assert min(len(f.descriptors) for f in stored.values()) > strongest
    # Every row, no cells: exactly the search over each image's first (strongest) rows.
    expected = nearest_in_images(
        query, [matchable_rows(stored[int(i)].descriptors[:strongest], rootsift) for i in ids]
    )
    np.testing.assert_array_equal(whole.nearest(query, ids, None, strongest), expected)
    everything = whole.nearest(query, ids, None)
    assert (everything <= expected).all() and (everything < expected).any()
    # Both kinds are cached side by side, each answering as a fresh shard does.
    cells = index.tree.top_cells(query, 2)
    fresh, _, _ = _whole_map_shard(store)
    np.testing.assert_array_equal(whole.nearest(query, ids, None), everything)
    for asked in (0, strongest):
        np.testing.assert_array_equal(
            whole.nearest(query, ids, cells, asked), fresh.nearest(query, ids, cells, asked)
        )
    shards = [StoredShard(db, "rooms", k, 2, cache_mb=64) for k in range(2)]
    together = ShardSet(2, call_directly(shards), [s.owned() for s in shards])
    np.testing.assert_array_equal(
        together.nearest(query, ids, cells, strongest), whole.nearest(query, ids, cells, strongest)
    )
    chosen = [int(i) for i in ids[:4]]
    limited = whole.verify(
        query, features.keypoints, chosen, VerificationOptions(features=strongest)
    )
    complete = whole.verify(query, features.keypoints, chosen, VerificationOptions())
    assert all(m.query_rows.max() < strongest > m.map_rows.max() for m in limited)
    assert any(m.query_rows.max() >= strongest for m in complete)
    store.close()
