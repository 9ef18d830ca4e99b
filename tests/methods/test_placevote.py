"""The default pipeline on generated scenes: places, views, refusals, metric poses."""

import cv2
import numpy as np
import pytest

import visloc.methods.placevote.prepared as prepared_module
from tests.synthetic import (
    RGBD_K,
    look_pose,
    random_homography,
    render_wall,
    textured_scene,
    wall_texture,
    warped_view,
    write_places,
    write_rgbd_frames,
)
from visloc.engine import LocalExecutor
from visloc.errors import IncompatibleMapError
from visloc.eval.queries import decision_evidence
from visloc.geometry.places import rotation_angle_deg
from visloc.io.images import centred_camera
from visloc.io.layouts import read_dataset
from visloc.mapping.build import IndexRequest, build_map
from visloc.methods import configure, get_method
from visloc.methods.placevote.decision import decide
from visloc.methods.placevote.neighbourhood import auto_hops, neighbour_likeness
from visloc.methods.placevote.options import DecisionOptions
from visloc.store import MapStore

INDEX = [IndexRequest(get_method("visloc").indexer, get_method("visloc").indexer.options)]


def _decided_again(result) -> str:
    """The status the evidence an evaluation records gives under the default thresholds."""
    e = decision_evidence(result)
    return decide(
        e["score"], e["rival_score"], e["view_inliers"], e["evidence_inliers"], DecisionOptions()
    )


def _query(room: int, seed: int = 77) -> np.ndarray:
    scene = textured_scene(100 + room)
    return warped_view(scene, random_homography(seed + room, scene.shape[:2], 1.5))


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    write_places(root / "data", n_places=4, views=3)
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        summary = build_map(
            read_dataset("folders", root / "data"), store, ex, name="rooms", indexes=INDEX
        )
        return summary, store.load_map(features="lazy")


def test_the_index_is_built_with_the_map(rooms):
    summary, map_data = rooms
    # Then the folders' neighbours, by the order of capture (none: each numbers its own).
    assert summary.steps[-2:] == ["index:visloc", "overlap"] and summary.artefacts == 1
    assert ("visloc", "index") in map_data.artefacts


def test_new_views_are_placed_and_verified(rooms):
    _, map_data = rooms
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    for room in range(4):
        result = localizer.locate(_query(room))
        assert result.status == "localized", result.reason
        assert _decided_again(result) == "localized"
        assert result.place == f"room-{room}" == result.view.place
        assert result.places[0].place == result.place
        best = result.candidates[0]
        assert best.image_id == result.view.image_id and best.inliers >= 30
        assert result.camera_pose is None  # no 3-D points in this map
        assert {"features_ms", "retrieval_ms", "matching_ms", "voting_ms"} <= set(result.timings)
    # Features came from the store through the bounded cache, not all at once.
    assert 0 < map_data.features.stats()["images"] <= 12


def test_place_matching_on_the_strongest_features_still_places_every_room(rooms):
    _, map_data = rooms
    strongest = ["voting.query_features=80", "voting.map_features=80"]
    limited = configure("visloc", strongest).create()
    limited.prepare(map_data)
    complete = configure("visloc").create()
    complete.prepare(map_data)
    for room in range(4):
        result, everything = limited.locate(_query(room)), complete.locate(_query(room))
        assert result.n_features > 80
        assert 0 < result.details["voters"] <= 80 < everything.details["voters"]
        assert result.status == "localized" and result.place == f"room-{room}"
        # Verification still matches every feature: the same view, the same inliers.
        assert result.details["verified"][0] == everything.details["verified"][0] | {
            "place_score": result.details["verified"][0]["place_score"]
        }


def test_a_followed_frame_verifies_only_the_images_expected(rooms):
    _, map_data = rooms
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    by_place = {}
    for image in sorted(map_data.images, key=lambda i: i.id):
        by_place.setdefault(map_data.place_name(image.place_id), []).append(image.id)
    expected = np.array(by_place["room-2"][::-1], np.int64)
    answer, evidence = localizer.observe(_query(2), within=expected)
    assert evidence.followed and evidence.image_ids.tolist() == expected.tolist()
    assert answer.status == "localized" and answer.place == "room-2"
    assert answer.view.image_id in expected.tolist() and answer.details["followed"] == 3
    assert "follow_ms" in answer.timings and "matching_ms" not in answer.timings
    assert (evidence.votes == 0).all() and evidence.verified.any()
    assert (evidence.inliers >= 12).all()  # every expected image verified
    # Expected elsewhere: nothing there verifies, so the frame is searched over the map.
    elsewhere = np.array(by_place["room-0"], np.int64)
    answer, evidence = localizer.observe(_query(2), within=elsewhere)
    assert not evidence.followed and not set(evidence.image_ids) <= set(elsewhere.tolist())
    assert answer.status == "localized" and answer.place == "room-2"
    assert {"follow_ms", "matching_ms"} <= set(answer.timings)
    unknown = localizer.observe(_query(2), within=np.array([10**9]))[1]
    assert not unknown.followed


def test_an_unrelated_image_is_not_found(rooms):
    _, map_data = rooms
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    for seed in (999, 4242):
        result = localizer.locate(textured_scene(seed))
        assert result.status == "not_found", result.details
        assert _decided_again(result) == "not_found"
        assert result.place is None and result.view is None and result.camera_pose is None
        assert "nothing in this map agrees" in result.reason


def test_one_scene_in_two_places_is_ambiguous(tmp_path):
    write_places(tmp_path / "data", n_places=3, views=2)
    # room-3 holds the very views of room-0: nothing tells the two apart.
    for view in (0, 1):
        source = tmp_path / "data" / "room-0" / f"view-{view}.png"
        target = tmp_path / "data" / "room-3" / f"view-{view}.png"
        target.parent.mkdir(exist_ok=True)
        target.write_bytes(source.read_bytes())
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(
            read_dataset("folders", tmp_path / "data"), store, ex, name="twins", indexes=INDEX
        )
        map_data = store.load_map()
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    result = localizer.locate(_query(0))
    assert result.status == "ambiguous", result.reason
    assert _decided_again(result) == "ambiguous"
    assert {"room-0", "room-3"} <= {p.place for p in result.places}
    assert "room-1" not in {p.place for p in result.places}
    assert result.reason.startswith("ambiguous between")
    assert localizer.locate(_query(1)).status == "localized"


def _wall_map(root):
    """Five posed RGB-D frames of one wall, their places clustered from the poses."""
    poses = [look_pose((0.15 * k - 0.3, 0.0, 0.0), 3.0 * k - 6) for k in range(5)]
    frames = write_rgbd_frames(root / "scene", poses)
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("7scenes", frames), store, ex, name="wall", indexes=INDEX)
        return store.load_map(features="lazy")


def _wall_view(root):
    """The wall's map, a localizer prepared on it, a view of the wall and its true pose."""
    map_data = _wall_map(root)
    truth = look_pose((0.05, 0.05, 0.2), -1.0)
    rgb, _ = render_wall(wall_texture(), truth)
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    return map_data, localizer, rgb, truth


def test_a_metric_pose_where_the_map_has_3d_points(tmp_path):
    map_data, localizer, rgb, truth = _wall_view(tmp_path)
    for camera, source in ((centred_camera(RGBD_K[0, 0], 640, 480), "given"), (None, "map")):
        result = localizer.locate(rgb, camera)
        pose = result.camera_pose
        assert pose is not None and pose.camera == source and pose.inliers >= 30
        estimate = np.array(pose.camera_to_world)
        assert np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) < 0.02
        assert rotation_angle_deg(estimate, truth) < 0.5
        assert 0 < pose.confidence <= 1
    # Followed (the wall's images verified, no retrieval): the pose from their matches.
    images = np.array([i.id for i in map_data.images], np.int64)
    answer, evidence = localizer.observe(rgb, None, within=images[:3])
    assert evidence.followed and answer.camera_pose is not None
    estimate = np.array(answer.camera_pose.camera_to_world)
    assert np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) < 0.02
    assert answer.details["matched_by"] == "verification"
    # Followed by projection from a predicted pose 3 cm and a degree off: the same pose.
    predicted = truth @ look_pose((0.03, 0.0, 0.0), 1.0)
    answer, evidence = localizer.observe(rgb, None, within=images[:3], predicted=predicted)
    assert evidence.followed and answer.details["matched_by"] == "projection"
    assert "follow_ms" not in answer.timings and answer.camera_pose.inliers >= 30
    estimate = np.array(answer.camera_pose.camera_to_world)
    assert np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) < 0.02
    assert rotation_angle_deg(estimate, truth) < 0.5


def test_a_query_of_another_size_is_posed_with_the_map_camera_scaled_or_not_at_all(tmp_path):
    map_data, localizer, rgb, truth = _wall_view(tmp_path)
    # Half the size: the map's intrinsics halved, the same pose.
    half = cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA)
    pose = localizer.locate(half).camera_pose
    assert pose is not None and pose.camera == "map"
    assert pose.focal_px == pytest.approx(RGBD_K[0, 0] / 2)
    assert np.linalg.norm(np.array(pose.camera_to_world)[:3, 3] - truth[:3, 3]) < 0.03
    # A crop of another aspect: nothing says what its camera is, so no metric pose...
    cropped = localizer.locate(np.ascontiguousarray(rgb[60:420]))
    assert cropped.status == "localized" and cropped.camera_pose is None
    assert cropped.details["pose"].startswith("unknown camera: the query is 640x360")
    # ...unless the focal length is estimated with it, or the camera is given.
    estimating = configure("visloc", ["pose.unknown_camera=estimate"]).create()
    estimating.prepare(map_data)
    assert estimating.locate(np.ascontiguousarray(rgb[60:420])).camera_pose is not None


def test_a_neighbourhood_beyond_the_reach_cap_is_cut_to_it(tmp_path, monkeypatch, caplog):
    map_data = _wall_map(tmp_path)
    assert map_data.edges
    localizer = configure("visloc", ["voting.hops=20"]).create()
    localizer.prepare(map_data)
    assert localizer.hops == 20  # a small graph: all of it within reach
    # A cap that holds each place with itself only: no neighbours, and the log says so.
    monkeypatch.setattr(prepared_module, "MAX_REACH_PAIRS", len(map_data.places))
    localizer = configure("visloc", ["voting.hops=20"]).create()
    localizer.prepare(map_data)
    assert localizer.hops == 0
    assert "voting.hops=20 reaches more than" in caplog.text
    # The query is still searched and decided (its neighbours now compete with it).
    answer = localizer.locate(render_wall(wall_texture(), look_pose((0, 0, 0.2), 0))[0])
    assert answer.status in ("localized", "ambiguous") and answer.candidates


def test_a_map_without_the_index_is_refused(tmp_path):
    write_places(tmp_path / "data", n_places=1, views=2)
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        dataset = read_dataset("folders", tmp_path / "data")
        build_map(dataset, store, ex, name="bare", indexes=[])
        data = store.load_map()
    with pytest.raises(IncompatibleMapError, match="map index --map bare --method visloc"):
        configure("visloc").create().prepare(data)


def _chain_alike_within(hops: int, n_places: int = 40, per_place: int = 1):
    """A chain of places, and the likeness of its images when a pair up to ``hops`` apart
    has similarity 0.5 and any other 0.1."""
    row_place = np.repeat(np.arange(n_places), per_place)
    edges = [(p, p + 1) for p in range(n_places - 1)]

    def similarity(a, b):
        return np.where(np.abs(row_place[a] - row_place[b]) <= hops, 0.5, 0.1)

    return row_place, edges, neighbour_likeness(row_place, edges, n_places, similarity)


@pytest.mark.parametrize(("alike", "picked"), [(0, 1), (1, 1), (3, 3), (5, 5), (9, 5)])
def test_the_neighbourhood_reaches_as_far_as_images_look_alike(alike, picked):
    row_place, edges, likeness = _chain_alike_within(alike)
    assert likeness.far == pytest.approx(0.1)  # most pairs beyond 5 hops are beyond 9 too
    assert auto_hops(row_place, edges, 40, likeness) == picked
    # Alike means `factor` times the far pairs' median: 0.5 is only 5x 0.1.
    assert auto_hops(row_place, edges, 40, likeness, factor=6.0) == 1
    assert auto_hops(row_place, edges, 40, likeness, factor=5.0) == picked


def test_without_far_pairs_the_neighbourhood_holds_about_five_images():
    # Five places of 4 images: every pair is within 4 hops, so nothing to compare with.
    row_place, edges, likeness = _chain_alike_within(3, n_places=5, per_place=4)
    assert likeness is None
    assert auto_hops(row_place, edges, 5, likeness) == 1
    # A corridor of one-image places takes 2 hops (5 images); no edges, 0.
    one_image_places, chain, _ = _chain_alike_within(3)
    assert auto_hops(one_image_places, chain, 40) == 2
    assert auto_hops(one_image_places, [], 40) == 0


def test_places_without_edges_do_not_hide_a_linked_part_of_the_map():
    # A corridor of 40 one-image places beside 2,000 images in places of their own (as the
    # distractors of a building-scale map): the far pairs come from the corridor alone.
    corridor, edges, _ = _chain_alike_within(3)
    row_place = np.concatenate([corridor, 40 + np.arange(2000)])

    def similarity(a, b):
        in_corridor = (row_place[a] < 40) & (row_place[b] < 40)
        close = np.abs(row_place[a] - row_place[b]) <= 3
        return np.where(in_corridor & close, 0.5, 0.1)

    likeness = neighbour_likeness(row_place, edges, 2040, similarity)
    assert likeness is not None and auto_hops(row_place, edges, 2040, likeness) == 3


@pytest.fixture(scope="module")
def orb_rooms(tmp_path_factory):
    from visloc.mapping.build import BuildOptions, ExtractorChoice

    root = tmp_path_factory.mktemp("orb-rooms")
    write_places(root / "data", n_places=4, views=3)
    options = BuildOptions(features=ExtractorChoice("orb-teblid"))
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(
            read_dataset("folders", root / "data"),
            store,
            ex,
            name="rooms",
            options=options,
            indexes=INDEX,
        )
        return store.load_map(features="lazy")


def test_a_map_of_binary_features_places_and_refuses_like_one_of_sift(orb_rooms):
    map_data = orb_rooms
    assert map_data.info.feature_options["extractor"] == "orb-teblid"
    stored = map_data.features_of([map_data.images[0].id])[map_data.images[0].id]
    assert stored.descriptors.shape[1] == 32 and stored.descriptors.dtype == np.uint8
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    for room in range(4):
        result = localizer.locate(_query(room))
        assert result.status == "localized", result.reason
        assert result.place == f"room-{room}" == result.view.place
        assert result.candidates[0].inliers >= 30
    unrelated = localizer.locate(textured_scene(999))
    assert unrelated.status == "not_found", unrelated.details


@pytest.mark.parametrize("method", ["thesis-sift", "hierarchical", "compact-topological"])
def test_methods_of_sift_alone_refuse_a_map_of_other_features(orb_rooms, method):
    localizer = configure(method).create()
    with pytest.raises(
        IncompatibleMapError, match=f"holds 'orb-teblid' features; method '{method}'"
    ):
        localizer.prepare(orb_rooms)


def test_a_build_of_other_features_for_a_sift_method_is_refused_before_extracting(tmp_path):
    from visloc.mapping.build import BuildOptions, ExtractorChoice

    write_places(tmp_path / "data", n_places=2, views=2)
    spec = get_method("hierarchical")
    request = IndexRequest(spec.indexer, spec.indexer.options, "hierarchical")
    options = BuildOptions(features=ExtractorChoice("orb-teblid"))
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(1) as ex:
        with pytest.raises(IncompatibleMapError, match="works with 'sift' features only"):
            build_map(
                read_dataset("folders", tmp_path / "data"),
                store,
                ex,
                name="m",
                options=options,
                indexes=[request],
            )
        assert store.list_maps() == []
