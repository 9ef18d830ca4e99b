import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tests.synthetic import (
    random_homography,
    seed_build_options,
    textured_scene,
    warped_view,
    write_image,
)
from visloc.engine import LocalExecutor
from visloc.errors import IncompatibleMapError
from visloc.index.vocabulary import VocabularyOptions
from visloc.io.layouts import read_dataset
from visloc.mapping.build import IndexRequest, build_map
from visloc.mapping.index import index_map
from visloc.methods import configure
from visloc.methods.hierarchical import INDEXER
from visloc.methods.hierarchical import index as hierarchical_index
from visloc.methods.hierarchical.index import HierarchicalIndexOptions
from visloc.methods.hierarchical.places import ColourClusterOptions
from visloc.store import MapStore

SMALL_VOCABULARY = VocabularyOptions(
    features_per_word=5, min_words=20, max_words=200, global_max_words=400
)


def _query(room: int, seed: int = 77) -> np.ndarray:
    scene = textured_scene(100 + room)
    return warped_view(scene, random_homography(seed + room, scene.shape[:2], 1.5))


@pytest.fixture(scope="module")
def sequence_map(tmp_path_factory):
    """A corridor-like sequence: three views of room 0, then of room 1, then of room 2."""
    root = tmp_path_factory.mktemp("sequence")
    for room in range(3):
        scene = textured_scene(100 + room)
        for v in range(3):
            view = warped_view(scene, random_homography(1000 * room + v, scene.shape[:2]))
            write_image(root / "data" / f"{3 * room + v:03d}.png", view)
    request = IndexRequest(INDEXER, HierarchicalIndexOptions(vocabulary=SMALL_VOCABULARY))
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        dataset = read_dataset("sequence", root / "data")
        summary = build_map(
            dataset, store, ex, name="seq", options=seed_build_options(), indexes=[request]
        )
        return summary, store.load_map()


def test_algorithm_1_finds_the_three_rooms(sequence_map):
    summary, map_data = sequence_map
    assert summary.places == 3 and summary.edges == 2
    by_place = {}
    for image in map_data.images:
        by_place.setdefault(map_data.place_name(image.place_id), []).append(image.name)
    assert sorted(by_place.values()) == [
        ["000.png", "001.png", "002.png"],
        ["003.png", "004.png", "005.png"],
        ["006.png", "007.png", "008.png"],
    ]
    assert summary.artefacts == 1  # one hierarchical index: signatures, Places, vocabularies


@pytest.mark.parametrize("method", ["hierarchical", "hierarchical-global"])
@pytest.mark.parametrize("weighting", ["paper", "idf"])
def test_new_views_are_found(sequence_map, method, weighting):
    _, map_data = sequence_map
    localizer = configure(method, [f"retrieval.weighting={weighting}"]).create()
    localizer.prepare(map_data)
    for room in range(3):
        result = localizer.locate(_query(room))
        assert result.status == "localized", result.reason
        assert result.view.image[:3] in {f"{3 * room + v:03d}" for v in range(3)}
        assert 0.1 <= result.score <= 1.0
        if method == "hierarchical":
            assert result.details["places"][0]["place"] == result.place
            assert set(result.timings) == {"features_ms", "segments_ms", "place_ms", "retrieval_ms"}


def test_place_ranking_puts_the_right_place_first(sequence_map):
    _, map_data = sequence_map
    localizer = configure("hierarchical", ["retrieval.places_considered=2"]).create()
    localizer.prepare(map_data)
    from visloc.features.colour import segment_signature

    for room in range(3):
        ranking = localizer.place_ranking(
            segment_signature(_query(room), localizer.segment_options).histograms
        )
        assert int(np.argmin(ranking)) == room
        assert len(localizer.locate(_query(room)).details["places"]) == 2


def test_an_unknown_place_gives_insufficient_information(sequence_map):
    # With Place vocabularies this small (<= 200 words) binary word vectors saturate: unknown
    # scenes still reach cosine ~0.6-0.7 and known ones >= 0.84, so the rule is tested at 0.8.
    _, map_data = sequence_map
    localizer = configure("hierarchical", ["decision.uncertain_below=0.8"]).create()
    localizer.prepare(map_data)
    for seed in (4242, 5, 6):
        result = localizer.locate(textured_scene(seed))
        assert result.status == "uncertain"
        assert result.reason.startswith("insufficient information")
    assert localizer.locate(_query(0)).status == "localized"


def test_given_places_are_kept_without_clustering(tmp_path):
    from tests.synthetic import write_places

    write_places(tmp_path / "data", n_places=2, views=2)
    request = IndexRequest(
        INDEXER,
        HierarchicalIndexOptions(
            vocabulary=SMALL_VOCABULARY,
            cluster_places=False,
            clustering=ColourClusterOptions(min_similar=1000),
        ),
    )
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        dataset = read_dataset("folders", tmp_path / "data")
        summary = build_map(dataset, store, ex, name="r", indexes=[request])
        data = store.load_map()
    assert summary.places == 2 and [p.name for p in data.places] == ["room-0", "room-1"]
    localizer = configure("hierarchical").create()
    localizer.prepare(data)
    assert localizer.locate(_query(1)).place == "room-1"


def test_plain_map_is_refused_until_indexed(tmp_path, sequence_map):
    from tests.synthetic import write_places

    write_places(tmp_path / "data", n_places=1, views=2)
    db = str(tmp_path / "m.db")
    with MapStore.open(db, create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("folders", tmp_path / "data"), store, ex, name="plain")
        data = store.load_map()
    with pytest.raises(IncompatibleMapError, match="map index --map plain --method hierarchical"):
        configure("hierarchical").create().prepare(data)


def test_an_index_added_later_equals_one_built_with_the_map(tmp_path, sequence_map):
    _, built = sequence_map
    root = tmp_path / "data"
    for image in built.images:
        write_image(root / image.name, __import__("cv2").imread(image.path)[:, :, ::-1])
    request = IndexRequest(INDEXER, HierarchicalIndexOptions(vocabulary=SMALL_VOCABULARY))
    db = str(tmp_path / "m.db")
    with MapStore.open(db, create=True) as store, LocalExecutor(2) as ex:
        dataset = read_dataset("sequence", root)
        build_map(dataset, store, ex, name="later", options=seed_build_options())
        done = index_map(store, "later", request)
        assert done["index"] == "hierarchical" and done["images"] == 9
        with pytest.raises(IncompatibleMapError, match="--replace"):
            index_map(store, "later", request)
        index_map(store, "later", request, replace=True)
        later = store.load_map("later")
    # The index computed on the stored map (signatures re-read from the files) ranks like the
    # one built with the map, and its Places are Algorithm 1's even though the map kept its
    # own sequence places.
    assert len(later.places) == 9
    for room in range(3):
        answers = []
        for map_data in (built, later):
            localizer = configure("hierarchical").create()
            localizer.prepare(map_data)
            result = localizer.locate(_query(room))
            answers.append((Path(result.view.image).name, round(result.score, 6)))
        assert answers[0] == answers[1]


def test_vocabularies_train_on_a_bounded_sample_and_index_every_feature(monkeypatch):
    trained_on = []
    train = hierarchical_index.train_vocabulary

    def recording_train(descriptors, *args):
        trained_on.append(len(descriptors))
        return train(descriptors, *args)

    monkeypatch.setattr(hierarchical_index, "train_vocabulary", recording_train)
    rng = np.random.default_rng(3)
    sets = [rng.integers(0, 255, (n, 128)).astype(np.float32) for n in (400, 300, 50)]
    options = VocabularyOptions(features_per_word=10, min_words=5, training_sample=120)
    index = hierarchical_index.build_index(sets, [7, 8, 9], 1000, options)
    # 750 features make 75 words, trained on 40 + 40 + 40 rows; all 750 get their word.
    assert trained_on == [120] and len(index.words) == 75
    assert index.n_occurrences == 750 and index.image_ids.tolist() == [7, 8, 9]
    unbounded = dataclasses.replace(options, training_sample=0)
    hierarchical_index.build_index(sets, [7, 8, 9], 1000, unbounded)
    assert trained_on == [120, 750]
