"""Neighbouring places from visual overlap and the order of capture: exact results on small
inputs, then a corridor mapped a folder per segment (real images), whose edges must be the
consecutive segments and nothing else."""

from __future__ import annotations

import numpy as np
import pytest

import visloc.api as visloc
from tests.test_cli import visloc as visloc_cli
from visloc.index.inverted_file import InvertedFile
from visloc.mapping.overlap import (
    OverlapOptions,
    candidate_pairs,
    capture_order_edges,
    overlap_votes,
    recording_key,
    wants_edges,
)
from visloc.store import MapStore


def test_a_recording_is_a_name_without_its_frame_number():
    assert recording_key("lvl3/clip_c030_frame_000006.jpg") == ("clip_c030_frame_#.jpg", 6)
    assert recording_key("0000123.jpg") == ("#.jpg", 123)
    assert recording_key("kitchen.jpg") is None


def test_consecutive_frames_in_different_places_join_them():
    names = ["a/v_frame_3.jpg", "b/v_frame_1.jpg", "a/v_frame_2.jpg", "c/w_frame_1.jpg", "x.jpg"]
    labels = np.array([0, 1, 0, 2, 2])
    # Recording v in frame order: 1 (place 1), 2 (place 0), 3 (place 0); w is one frame.
    assert capture_order_edges(names, labels) == [(0, 1, 1)]
    # Every place numbering its own images from 1 tells no order across places.
    per_folder = ["a/IMG_1.jpg", "a/IMG_2.jpg", "b/IMG_1.jpg", "b/IMG_2.jpg"]
    assert capture_order_edges(per_folder, np.array([0, 0, 1, 1])) == []


def test_each_image_gets_its_most_similar_image_in_each_of_the_most_similar_places():
    # Images 0, 1 in place 0; 2, 3 in place 1; 4 in place 2. Image 0 shares words with 3
    # (two) and 4 (one), never with 2.
    words = [[0, 1, 2], [5, 6], [7], [0, 1, 8], [2, 9]]
    inverted = InvertedFile.build([np.array(w) for w in words], np.arange(5) + 100, 10)
    places = np.array([0, 0, 1, 1, 2])
    chosen, similarity = candidate_pairs(inverted, places, 2)
    assert chosen[0].tolist() == [3, 4]
    assert similarity[0, 0] > similarity[0, 1] > 0
    # Image 2 shares nothing with any other place: no candidates.
    assert chosen[2].tolist() == [-1, -1]


def test_an_image_votes_only_for_a_place_it_overlaps_clearly():
    places = np.array([0, 0, 1, 2])
    chosen = np.array([[2, 3], [2, 3], [0, 3], [0, 2]])
    options = OverlapOptions(min_inliers=12, place_ratio=2.0)
    inliers = np.array(
        [
            [40, 10],  # clearly place 1: a vote for (0, 1)
            [40, 30],  # place 1 and place 2 alike (a look-alike): no vote
            [11, 0],  # below the chance floor: no vote
            [5, 60],  # clearly place 1 (image 2): a vote for (1, 2)
        ]
    )
    assert overlap_votes(places, chosen, inliers, options) == {(0, 1): 1, (1, 2): 1}


def test_edges_are_found_where_the_layout_gives_none_unless_asked():
    assert wants_edges(OverlapOptions(), has_edges=False)
    assert not wants_edges(OverlapOptions(), has_edges=True)
    assert wants_edges(OverlapOptions(edges="on"), has_edges=True)
    assert not wants_edges(OverlapOptions(edges="off"), has_edges=False)


def _segments(refs, folder, named):
    for k, image in enumerate(refs):
        segment = folder / f"seg-{k // 10:02d}"
        segment.mkdir(parents=True, exist_ok=True)
        (segment / named(k, image)).symlink_to(image)
    return folder


def _edges(db, name):
    with MapStore.open(db) as store:
        map_data = store.load_map(name, features="none", artefacts=False)
    place = {p.id: p.name for p in map_data.places}
    return sorted(tuple(sorted((place[a], place[b]))) for a, b, _ in map_data.edges)


@pytest.mark.data
def test_a_corridor_a_folder_per_segment_joins_consecutive_segments(shared_data, tmp_path):
    refs = sorted((shared_data / "corridor" / "ref").glob("*.jpg"))
    consecutive = [(f"seg-{k:02d}", f"seg-{k + 1:02d}") for k in range(11)]
    db = str(tmp_path / "map.db")
    # Frame numbers in the names: the order of capture joins the segments.
    numbered = _segments(refs, tmp_path / "numbered", lambda k, image: image.name)
    summary = visloc.build(numbered, db, layout="folders", name="numbered")
    assert _edges(db, "numbered") == consecutive
    assert summary.edges_by == {"layout": 0, "overlap": 0, "capture_order": 11, "pairs_verified": 0}
    # No order in the names: what the images show joins them, where asked.
    views = _segments(refs, tmp_path / "views", lambda k, image: f"view-{chr(97 + k % 10)}.jpg")
    visloc.build(views, db, layout="folders", name="unordered")
    assert _edges(db, "unordered") == []
    summary = visloc.build(
        views, db, layout="folders", name="views", settings=["overlap.visual=true"]
    )
    assert _edges(db, "views") == consecutive
    assert summary.edges_by["overlap"] == 11 and summary.edges_by["capture_order"] == 0
    assert 0 < summary.edges_by["pairs_verified"] <= 111 * OverlapOptions().places_per_image
    # The cost bound cuts the images verified, not the map their candidates come from.
    capped = ["overlap.visual=true", "overlap.max_pairs=30"]
    summary = visloc.build(views, db, layout="folders", name="capped", settings=capped)
    assert 0 < summary.edges_by["pairs_verified"] <= 30


@pytest.mark.data
def test_map_index_finds_the_neighbours_of_a_map_built_without_its_index(shared_data, tmp_path):
    refs = sorted((shared_data / "corridor" / "ref").glob("*.jpg"))
    numbered = _segments(refs, tmp_path / "numbered", lambda k, image: image.name)
    db = str(tmp_path / "map.db")
    built = visloc_cli("map", "build", str(numbered), "--db", db, "--name", "c", "--no-image-index")
    assert built.returncode == 0, built.stderr
    assert _edges(db, "c") == []
    indexed = visloc_cli("map", "index", "--db", db, "--map", "c", "--method", "visloc")
    assert indexed.returncode == 0, indexed.stderr
    assert "11 by the order of capture" in indexed.stdout
    assert _edges(db, "c") == [(f"seg-{k:02d}", f"seg-{k + 1:02d}") for k in range(11)]
