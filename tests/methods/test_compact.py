import numpy as np
import pytest

from tests.synthetic import random_homography, textured_scene, warped_view, write_places
from visloc.engine import LocalExecutor
from visloc.errors import IncompatibleMapError
from visloc.eval.compact import compact_study, precision_at_recall
from visloc.io.layouts import Query, read_dataset
from visloc.mapping.build import IndexRequest, build_map
from visloc.methods import configure
from visloc.methods.compact.index import CompactIndex, CompactIndexer, CompactIndexOptions
from visloc.methods.indexing import ARTEFACT_NAME
from visloc.store import MapStore

OPTIONS = CompactIndexOptions(n_categories=60, features_per_codeword=4)


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    root = tmp_path_factory.mktemp("compact")
    write_places(root / "data", n_places=3, views=4)
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        summary = build_map(
            read_dataset("folders", root / "data"),
            store,
            ex,
            name="rooms",
            indexes=[IndexRequest(CompactIndexer(), OPTIONS)],
        )
        return root, summary, store.load_map()


def _query(room: int) -> np.ndarray:
    scene = textured_scene(100 + room)
    return warped_view(scene, random_homography(55 + room, scene.shape[:2], 1.5))


def test_build_stores_masks_categories_codebook(rooms):
    _, summary, data = rooms
    assert summary.artefacts == 1
    index = CompactIndex.from_arrays(*data.artefacts[("compact-topological", ARTEFACT_NAME)])
    assert index.options["n_categories"] == 60
    assert index.place_names == ["room-0", "room-1", "room-2"]
    assert index.counts.sum() == sum(len(f) for f in data.features.values())
    outliers, selected = index.outlier_keep > 0, index.selected_keep > 0
    assert not (selected & ~outliers).any(), "selection only keeps outlier-free keypoints"
    assert 0.3 < selected.sum() / outliers.sum() < 0.7  # about 48 % kept
    assert index.centres.shape == (60, 128)


@pytest.mark.parametrize(
    "variant",
    [[], ['compact.stage="plain"'], ['compact.stage="outliers"'], ["compact.codebook=true"]],
)
def test_votes_find_the_room(rooms, variant):
    _, _, data = rooms
    localizer = configure("compact-topological", variant).create()
    localizer.prepare(data)
    for room in range(3):
        result = localizer.locate(_query(room))
        assert result.place == f"room-{room}", result.details
        assert result.status == "localized"
        assert result.candidates[0].place == result.place
        assert max(result.details["votes"], key=result.details["votes"].get) == result.place


def test_precision_at_recall():
    scores = np.array([9, 8, 7, 6, 5, 4])
    correct = np.array([1, 0, 1, 0, 1, 1], dtype=bool)
    # 60 % of 4 correct = 3 (ceil 2.4): found at depth 5 -> 3 / 5.
    assert precision_at_recall(scores, correct, 0.6) == pytest.approx(0.6)
    assert precision_at_recall(scores, correct, 0.25) == 1.0


def test_study_runs_every_variant(rooms, tmp_path):
    root, _, data = rooms
    queries = []
    for room in range(3):
        path = root / f"q{room}.png"
        from tests.synthetic import write_image

        write_image(path, _query(room))
        queries.append(Query(path.name, path, truth_place=f"room-{room}"))
    metrics, _ = compact_study(
        data, queries, tmp_path, psis=[30, 60], eliminated=[0.3], options=OPTIONS
    )
    labels = [r["variant"] for r in metrics["variants"]]
    assert labels[:2] == ["plain SIFT", "outlier removal"]
    assert "codebook Ψ=60" in labels and "entropy Ψ=30 eliminate 30%" in labels
    for row in metrics["variants"]:
        assert row["place_accuracy"] == 1.0
    codebook = next(r for r in metrics["variants"] if r["variant"].startswith("codebook"))
    assert codebook["features"] < metrics["variants"][0]["features"] / 3
    assert (tmp_path / "compact_selection.png").is_file()


def test_plain_map_needs_compact_build(tmp_path):
    write_places(tmp_path / "data", n_places=1, views=2)
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("folders", tmp_path / "data"), store, ex, name="p")
        data = store.load_map()
    with pytest.raises(IncompatibleMapError, match="compact-topological"):
        configure("compact-topological").create().prepare(data)
    plain = configure("compact-topological", ['compact.stage="plain"']).create()
    plain.prepare(data)
    assert plain.locate(_query(0)).place == "room-0"
