"""Quality floors on the real images in $VISLOC_DATA (skipped, with the reason, where absent).

The floors sit a little under what the methods reach on this data (docs/results.md), so a
regression in any stage fails them.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from tests.synthetic import textured_scene
from visloc.engine import LocalExecutor
from visloc.eval.queries import load_queries, run_queries
from visloc.eval.studies import loo_study
from visloc.io.images import load_image
from visloc.io.layouts import read_dataset
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.build import IndexRequest, build_map
from visloc.methods import configure, get_method
from visloc.store import MapStore

pytestmark = pytest.mark.data


def read_7scenes(scene, options):
    return read_dataset("7scenes", scene, options)


def queries_from_7scenes(scene, options, map_data):
    return load_queries("7scenes", scene, options, None, map_data)


def index_of(method, **options):
    indexer = get_method(method).indexer
    return [IndexRequest(indexer, dataclasses.replace(indexer.options, **options), method)]


def _query_metrics(map_data, queries, method):
    localizer = configure(method).create()
    localizer.prepare(map_data)
    try:
        return run_queries(localizer, map_data, queries).metrics
    finally:
        localizer.close()


@pytest.fixture(scope="module")
def kitchen(shared_data, tmp_path_factory):
    """Every 8th 7-Scenes frame (100) as the map, 10 places derived from the poses."""
    scene = shared_data / "7scenes-redkitchen"
    db = str(tmp_path_factory.mktemp("kitchen") / "map.db")
    with MapStore.open(db, create=True) as store, LocalExecutor() as executor:
        summary = build_map(
            read_7scenes(scene, SevenScenesOptions(stride=8)), store, executor, name="kitchen"
        )
        map_data = store.load_map()
    queries = queries_from_7scenes(scene, SevenScenesOptions(stride=40, offset=4), map_data)
    return summary, map_data, queries


def test_kitchen_map(kitchen):
    summary, map_data, queries = kitchen
    assert (summary.places, summary.images) == (10, 100)
    assert summary.skipped == []
    assert len(queries) == 20
    assert len(map_data.edges) >= 9  # the trajectory visits every place


@pytest.mark.parametrize(
    ("method", "place_floor", "near_floor"),
    [("thesis-sift", 0.9, 0.9), ("visloc-exhaustive", 0.9, 0.9), ("visloc", 0.9, 0.9)],
)
def test_kitchen_held_out_frames(kitchen, method, place_floor, near_floor):
    _, map_data, queries = kitchen
    metrics = _query_metrics(map_data, queries, method)
    assert metrics["place_recall_at_1"] >= place_floor
    assert metrics["recall_at_1"] >= near_floor  # the returned view within 0.5 m and 30°
    assert metrics["view_position_error_median_m"] < 0.25


def test_a_held_out_frame_of_another_size_is_posed_with_the_map_camera_scaled_or_not(kitchen):
    # Held-out frames resized (the map's camera scaled: the same pose), cropped and tiled into
    # a panorama (another aspect: no metric pose, and the answer says why) — never the map's
    # focal length at another size.
    _, map_data, queries = kitchen
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    positions = []
    for query in queries[:6]:
        rgb = load_image(query.path)
        full = localizer.locate(rgb).camera_pose
        half = localizer.locate(cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA))
        assert full is not None and half.camera_pose is not None
        assert half.camera_pose.focal_px == pytest.approx(full.focal_px / 2)
        positions.append(np.linalg.norm(np.subtract(half.camera_pose.position, full.position)))
        for other in (rgb[60:420], np.concatenate([rgb] * 4, axis=1)):
            answer = localizer.locate(np.ascontiguousarray(other))
            assert answer.camera_pose is None
            if answer.status == "localized":
                assert answer.details["pose"].startswith("unknown camera")
    assert np.median(positions) < 0.05


def test_kitchen_leave_one_out(kitchen, tmp_path):
    _, map_data, _ = kitchen
    with LocalExecutor() as executor:
        metrics, _ = loo_study(map_data, configure("thesis-sift"), executor, tmp_path)
    scores = metrics["scores"]
    assert metrics["images"] == 100
    assert scores["2min"]["accuracy"] >= 0.83  # measured 0.88
    assert scores["sum"]["accuracy"] >= 0.83  # measured 0.88
    assert scores["2min"]["auc"] >= 0.94  # measured 0.97
    assert (tmp_path / "loo_roc.png").is_file()


@pytest.fixture(scope="module")
def corridor(shared_data, tmp_path_factory):
    root = shared_data / "corridor"
    db = str(tmp_path_factory.mktemp("corridor") / "map.db")
    with MapStore.open(db, create=True) as store, LocalExecutor() as executor:
        build_map(read_dataset("sequence", root / "ref"), store, executor, name="corridor")
        map_data = store.load_map()
    queries = load_queries("sequence", root / "query", None, root / "ground_truth.csv", map_data)
    return map_data, queries


def test_corridor_recall(corridor):
    map_data, queries = corridor
    assert len(queries) == 111
    thesis = _query_metrics(map_data, queries, "thesis-sift")
    default = _query_metrics(map_data, queries, "visloc")
    assert thesis["recall_at_1"] >= 0.38
    assert default["recall_at_1"] >= 0.60
    assert default["recall_at_1"] > thesis["recall_at_1"]
    assert default["recall_at_5"] >= 0.85


def test_corridor_neighbourhood_spans_the_frames_that_look_alike(corridor):
    map_data, _ = corridor
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    # Frames 2 apart share words at 2.85x the rate of distant ones, 3 apart at 2.12x
    # (docs/results.md §6): 2 hops at the default 2.5x, 3 at 2x.
    assert localizer.hops == 2
    assert localizer.likeness.radius(2.0) == 3


@pytest.fixture(scope="module")
def loop(shared_data, tmp_path_factory):
    """The loop's first traversal (images 1-40) as the map, its revisits as the queries."""
    samples = shared_data / "rtabmap-loop" / "samples"
    first_pass = tmp_path_factory.mktemp("loop") / "first-pass"
    first_pass.mkdir()
    for number in range(1, 41):
        (first_pass / f"{number}.jpg").symlink_to(samples / f"{number}.jpg")
    db = str(first_pass.parent / "map.db")
    with MapStore.open(db, create=True) as store, LocalExecutor() as executor:
        build_map(read_dataset("sequence", first_pass), store, executor, name="loop")
        map_data = store.load_map()
    truth = shared_data / "rtabmap-loop" / "loop_closures.csv"
    return map_data, load_queries("sequence", samples, None, truth, map_data)


def test_loop_revisits(loop):
    map_data, queries = loop
    assert len(queries) == 44
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    # The loop's samples share words only with the next one: its neighbours are 1 hop away.
    assert localizer.hops == 1
    metrics = _query_metrics(map_data, queries, "visloc")
    # 0.977 on five vocabularies (0.909-0.932 with the 2 hops the image count gave).
    assert metrics["recall_at_1"] >= 0.95
    assert metrics["false_positive_rate"] <= 0.03


@pytest.fixture(scope="module")
def kitchen_hierarchical(shared_data, tmp_path_factory):
    """Every 10th 7-Scenes frame with colour-derived Places and per-Place vocabularies."""
    from visloc.index.vocabulary import VocabularyOptions

    scene = shared_data / "7scenes-redkitchen"
    db = str(tmp_path_factory.mktemp("kitchen-h") / "map.db")
    with MapStore.open(db, create=True) as store, LocalExecutor() as executor:
        summary = build_map(
            read_7scenes(scene, SevenScenesOptions(stride=10)),
            store,
            executor,
            name="kitchen-h",
            indexes=index_of("hierarchical", vocabulary=VocabularyOptions(global_max_words=1024)),
        )
        map_data = store.load_map()
    queries = queries_from_7scenes(scene, SevenScenesOptions(stride=40, offset=5), map_data)
    return summary, map_data, queries


@pytest.mark.parametrize(
    ("method", "floor"), [("hierarchical", 0.85), ("hierarchical-global", 0.9)]
)
def test_kitchen_hierarchical(kitchen_hierarchical, method, floor):
    summary, map_data, queries = kitchen_hierarchical
    assert 15 <= summary.places <= 45  # measured 30 Places for 80 frames
    metrics = _query_metrics(map_data, queries, method)
    assert metrics["recall_at_1"] >= floor  # measured 0.95 and 1.0
    assert metrics["false_positive_rate"] <= 0.1
    assert metrics["view_position_error_median_m"] < 0.2


def test_kitchen_compact_topological(shared_data, tmp_path):
    """Every 10th frame, pose-derived places; 10 held-out queries; Ψ = 500, 52 % eliminated."""
    from visloc.eval.compact import compact_study

    scene = shared_data / "7scenes-redkitchen"
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor() as ex:
        build_map(
            read_7scenes(scene, SevenScenesOptions(stride=10)),
            store,
            ex,
            name="c",
            indexes=index_of("compact-topological"),
        )
        map_data = store.load_map()
    queries = queries_from_7scenes(scene, SevenScenesOptions(stride=80, offset=5), map_data)
    metrics, _ = compact_study(map_data, queries, tmp_path, psis=[500], eliminated=[])
    rows = {r["variant"]: r for r in metrics["variants"]}
    # Measured on these 10 queries: outliers 7.5 %; place accuracy 0.9, 0.9, 0.7;
    # precision at 60 % recall 0.59, 0.48, 0.64; codebook 4.3 % of the plain map.
    assert 2.0 <= metrics["outliers_removed_pct"] <= 20.0
    assert rows["plain SIFT"]["place_accuracy"] >= 0.8
    assert rows["entropy Ψ=500 eliminate 52%"]["place_accuracy"] >= 0.8
    assert rows["codebook Ψ=500"]["place_accuracy"] >= 0.6
    assert rows["plain SIFT"]["precision_at_60_recall"] >= 0.5
    assert rows["entropy Ψ=500 eliminate 52%"]["precision_at_60_recall"] >= 0.4
    assert rows["codebook Ψ=500"]["precision_at_60_recall"] >= 0.55
    assert rows["codebook Ψ=500"]["size_vs_plain_pct"] < 10.0


def test_asift_3d_metric_pose(shared_data, tmp_path):
    """Every 20th frame as the 3D feature map; three held-out frames located metrically."""
    import numpy as np

    from visloc.geometry.places import rotation_angle_deg
    from visloc.io.images import load_image

    scene = shared_data / "7scenes-redkitchen"
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor() as ex:
        build_map(read_7scenes(scene, SevenScenesOptions(stride=20)), store, ex, name="k3d")
        map_data = store.load_map()
    features = next(iter(map_data.features.values()))
    assert np.isfinite(features.points3d).all(axis=1).mean() > 0.8
    localizer = configure("asift-3d").create()
    localizer.prepare(map_data)
    for frame in (150, 333, 610):  # measured: 0.022 m 1.1°, 0.002 m 1.0°, 0.006 m 1.1°
        result = localizer.locate(load_image(scene / "frames" / f"frame-{frame:06d}.color.jpg"))
        truth = np.loadtxt(scene / "frames" / f"frame-{frame:06d}.pose.txt")
        estimate = np.array(result.camera_pose.camera_to_world)
        assert result.status == "localized"
        assert np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) < 0.1
        assert rotation_angle_deg(estimate, truth) < 3.0
        (alternative,) = result.alternatives
        assert alternative.estimator == "triangulation"
        triangulated = np.array(alternative.position)
        assert np.linalg.norm(triangulated - truth[:3, 3]) < 0.1
    # A corridor image has no place in the kitchen: a handful of chance PnP inliers
    # (measured 14) is not an answer, and no pose is given.
    corridor = sorted((shared_data / "corridor" / "query").iterdir())[0]
    result = localizer.locate(load_image(corridor))
    assert result.status == "uncertain" and result.details["inliers"] < 60
    assert result.camera_pose is None
    # A generated texture matches nothing: the pose is unknown, not a scan's pose.
    result = localizer.locate(textured_scene(7, (480, 640)))
    assert result.status == "uncertain" and result.camera_pose is None
    assert "pose unknown" in (result.reason or "")
    localizer.close()
    # An uncalibrated query: the focal length is estimated with the pose.
    estimating = configure("asift-3d", ["asift.unknown_camera=estimate"]).create()
    estimating.prepare(map_data)
    result = estimating.locate(load_image(scene / "frames" / "frame-000333.color.jpg"))
    estimating.close()
    truth = np.loadtxt(scene / "frames" / "frame-000333.pose.txt")
    assert result.camera_pose.camera == "estimated"
    assert 480 <= result.camera_pose.focal_px <= 600  # measured 518.7 px (shipped K: 585)
    assert np.linalg.norm(np.array(result.camera_pose.position) - truth[:3, 3]) < 0.1


def test_7scenes_without_poses_is_registered(shared_data, tmp_path):
    """Every 20th frame, poses ignored: registration, loop closures, pose graph."""
    scene = shared_data / "7scenes-redkitchen"
    dataset = read_7scenes(scene, SevenScenesOptions(stride=20, ignore_poses=True))
    assert dataset.needs_registration and all(r.pose is None for r in dataset.images)
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor() as ex:
        summary = build_map(dataset, store, ex, name="registered")
        map_data = store.load_map()
    report = summary.registration
    assert report["failed_links"] == [] and report["loop_closures"] >= 10  # measured 32
    assert report["error"]["ate_rmse_m"] < 0.1  # measured 0.053 m (0.076 m without the graph)
    assert report["error"]["ate_rmse_m"] <= report["odometry_error"]["ate_rmse_m"]
    assert summary.places == 10 and all(i.pose is not None for i in map_data.images)


def test_colour_focal_length_from_the_maps_frames(shared_data):
    from visloc.errors import DatasetError
    from visloc.eval.calibration import focal_study

    scene = shared_data / "7scenes-redkitchen"
    metrics = focal_study(scene, stride=20, gap=10, until=400)
    # Frames 0, 20, ..., 380 each paired with the frame 10 later: all before 400.
    assert metrics["pairs"] == 20
    assert 500 <= metrics["estimated_focal"] <= 530  # measured 512.4 px
    assert metrics["estimated_median_px"] < 0.7 * metrics["shipped_median_px"]  # 1.55 vs 3.26
    with pytest.raises(DatasetError, match="no frame pairs"):
        focal_study(scene, stride=20, gap=10, until=10)


def test_map3d_study_scores_hits_and_poses(shared_data, tmp_path):
    """First half of the trajectory as the map, queries from anywhere, spread by angle."""
    from contextlib import contextmanager

    from visloc.eval.map3d import comparison_methods, map3d_study

    @contextmanager
    def quiet(_label):
        yield lambda done, total: None

    scene = shared_data / "7scenes-redkitchen"
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor() as ex:
        options = SevenScenesOptions(stride=20, until=400, focal=518.2)
        build_map(read_7scenes(scene, options), store, ex, name="half")
        map_data = store.load_map()
    candidates = queries_from_7scenes(scene, SevenScenesOptions(stride=50, offset=5), map_data)
    metrics, section = map3d_study(
        map_data,
        scene,
        candidates,
        tmp_path / "report",
        max_queries=4,
        methods=comparison_methods(["asift.max_tilt=2"]),
        progress=quiet,
    )
    assert metrics["queries"] == 4 and len(section.figures) == 4
    hits = {r["method"]: r["hit_rate_overlap_0.25"] for r in metrics["hit_rate"]}
    assert set(hits) == {"asift-3d", "sift-3d", "hierarchical-global"}
    assert hits["asift-3d"] >= 0.75 and hits["sift-3d"] >= 0.75  # measured 1.0 both
    pnp = next(r for r in metrics["pose_errors"] if r["estimator"] == "PnP")
    assert pnp["pose_position_error_median_m"] < 0.15  # measured 0.03 m
    size = metrics["map_size"]
    assert size["dense_points"] > 100 * size["feature_points"] > 0


def test_asift_3d_tasks_on_ray_give_the_local_answer(shared_data, tmp_path):
    """The same query located with its views, scans and PnP as Ray tasks and as threads."""
    pytest.importorskip("ray", reason="the ray package is not installed")
    import numpy as np

    from visloc.io.images import load_image

    scene = shared_data / "7scenes-redkitchen"
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor() as ex:
        build_map(read_7scenes(scene, SevenScenesOptions(stride=80)), store, ex, name="k10")
        map_data = store.load_map()
    query = load_image(scene / "frames" / "frame-000333.color.jpg")
    poses = {}
    for executor in ("local", "ray"):
        localizer = configure(
            "asift-3d", ["asift.max_tilt=1", f"executor.kind={executor}", "executor.workers=2"]
        ).create()
        try:
            localizer.prepare(map_data)
            result = localizer.locate(query)
        finally:
            localizer.close()
        assert result.status == "localized"
        poses[executor] = np.array(result.camera_pose.camera_to_world)
    np.testing.assert_allclose(poses["ray"], poses["local"], atol=1e-9)
