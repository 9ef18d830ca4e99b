"""The retrieval study on a generated map: a warped view of each place is found in the
first ranks of both the image index and exhaustive matching; a foreign image is not."""

from __future__ import annotations

from tests.synthetic import (
    random_homography,
    textured_scene,
    warped_view,
    write_image,
    write_places,
)
from visloc.engine import LocalExecutor
from visloc.eval.retrieval import retrieval_recall
from visloc.io.layouts import Query, read_dataset
from visloc.mapping.build import build_map
from visloc.store import MapStore


def test_retrieval_recall_of_index_and_exhaustive(tmp_path):
    write_places(tmp_path / "data", n_places=4, views=3)
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor() as ex:
        build_map(read_dataset("folders", tmp_path / "data"), store, ex, name="rooms")
        map_data = store.load_map()
    queries = []
    for p in range(4):
        scene = textured_scene(100 + p)
        path = tmp_path / "q" / f"q{p}.png"
        write_image(path, warped_view(scene, random_homography(40 + p, scene.shape[:2])))
        queries.append(Query(path.name, path, truth_place=f"room-{p}"))
    # A query whose truth is a place the map does not have: never correct, at any rank.
    queries.append(Query("q0-elsewhere", tmp_path / "q" / "q0.png", truth_place="attic"))
    recall = retrieval_recall(map_data, queries, ks=(1, 3, 12))
    for ranking in ("retrieval", "visloc-exhaustive"):
        assert recall[ranking] == {"recall_at_1": 0.8, "recall_at_3": 0.8, "recall_at_12": 0.8}
