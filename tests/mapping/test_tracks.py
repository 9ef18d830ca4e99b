"""Tracks: the same surface point seen by several views merged into one 3-D point — exact on
small generated views, and on a 7-Scenes map a COLMAP model pycolmap can bundle-adjust."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_cli import visloc
from visloc.mapping.tracks import (
    TrackOptions,
    View,
    agreeing,
    build_tracks,
    neighbour_pairs,
)

K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])


def camera_at(x: float, yaw_deg: float = 0.0) -> np.ndarray:
    """A camera-to-world pose at (x, 0, 0) looking along +z, turned by ``yaw_deg``."""
    yaw = np.radians(yaw_deg)
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
    pose[0, 3] = x
    return pose


def view_of(points: np.ndarray, pose: np.ndarray, depth_noise: float = 0.0) -> View:
    """A view whose keypoints are the points' exact projections and whose depth points are
    the points themselves (moved ``depth_noise`` metres along z)."""
    local = (points - pose[:3, 3]) @ pose[:3, :3]
    pixels = local[:, :2] / local[:, 2:] * 100 + 50
    moved = points + np.array([0, 0, depth_noise])
    return View(pose, K, pixels.astype(np.float32), moved)


POINTS = np.array([[0.0, 0, 2], [0.3, 0.1, 2.5], [-0.2, -0.1, 3]])


def test_neighbouring_views_are_near_and_look_the_same_way():
    poses = np.stack([camera_at(0), camera_at(0.1), camera_at(0.2), camera_at(0.15, 120)])
    pairs = neighbour_pairs(poses, TrackOptions(neighbours=2, max_angle_deg=60))
    # The turned camera is near but looks away: it pairs with nothing.
    assert pairs.tolist() == [[0, 1], [0, 2], [1, 2]]
    assert neighbour_pairs(poses[:1], TrackOptions()).shape == (0, 2)


def test_matches_whose_points_disagree_join_nothing():
    a, b = view_of(POINTS, camera_at(0)), view_of(POINTS, camera_at(0.2))
    rows = np.array([0, 1, 2])
    assert agreeing(a, b, rows, rows, TrackOptions()).tolist() == [True, True, True]
    # A wrong match (0 with 2) reprojects far from its keypoint.
    assert agreeing(a, b, rows, np.array([2, 1, 0]), TrackOptions()).tolist() == [
        False, True, False,
    ]  # fmt: skip
    # The same pixels, the depth 10 % off: not the same surface point.
    off = view_of(POINTS, camera_at(0.2), depth_noise=0.25)
    assert not agreeing(a, off, rows, rows, TrackOptions()).any()


def test_observations_chained_through_views_are_one_point_with_its_error():
    views = [view_of(POINTS, camera_at(x)) for x in (0.0, 0.1, 0.2)]
    pairs = np.array([[0, 1], [1, 2]])
    rows = np.arange(3)
    # Point 0 is matched a-b and b-c (a track of 3); point 1 only a-b; point 2 never.
    matches = [(rows[:2], rows[:2]), (rows[:1], rows[:1])]
    tracks = build_tracks(views, pairs, matches, TrackOptions())
    assert tracks.length.tolist() == [3, 2] and tracks.mean_length == 2.5
    np.testing.assert_allclose(tracks.xyz, POINTS[:2], atol=1e-6)
    assert tracks.error_px.max() < 1e-3
    seen = {
        (int(v), int(k)): int(p)
        for v, k, p in zip(tracks.view, tracks.keypoint, tracks.point, strict=False)
    }
    assert seen[(0, 0)] == seen[(1, 0)] == seen[(2, 0)] == 0
    assert seen[(0, 1)] == seen[(1, 1)] == 1 and seen[(0, 2)] == -1  # seen once: left out
    singles = build_tracks(views, pairs, matches, TrackOptions(min_track_length=1))
    assert sorted(singles.length.tolist()) == [1, 1, 1, 1, 2, 3]


def test_a_view_keeps_one_observation_of_a_point():
    views = [view_of(POINTS, camera_at(x)) for x in (0.0, 0.1)]
    # Keypoints 0 and 1 of view b both joined to keypoint 0 of view a: b keeps the one that
    # reprojects onto the merged point (0), and 1 is a point of its own.
    tracks = build_tracks(
        views, np.array([[0, 1]]), [(np.array([0, 0]), np.array([0, 1]))], TrackOptions()
    )
    assert tracks.length.tolist() == [2]
    np.testing.assert_allclose(tracks.xyz[0], POINTS[0], atol=1e-6)
    in_track = sorted(
        (int(v), int(k))
        for v, k, p in zip(tracks.view, tracks.keypoint, tracks.point, strict=False)
        if p == 0
    )
    assert in_track == [(0, 0), (1, 0)]


@pytest.mark.data
def test_a_kitchen_map_exports_tracks_colmap_can_bundle_adjust(shared_data, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    db = str(tmp_path / "map.db")
    built = visloc(
        "map", "build", str(shared_data / "7scenes-redkitchen"), "--layout", "7scenes",
        "--stride", "5", "--until", "400", "--focal", "525", "--db", db, "--name", "k5",
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    model_dir = tmp_path / "model"
    run = visloc("map", "export", "--db", db, "--colmap", str(model_dir))
    assert run.returncode == 0, run.stderr
    assert "mean track length 3." in " ".join(run.stdout.split())
    model = pycolmap.Reconstruction(str(model_dir))
    assert model.num_reg_images() == 80
    # Measured 3.78 (80 views; a map of every 10th frame 3.02, every 8th of all 800 3.27).
    assert model.compute_mean_track_length() >= 3.0
    ours = {p: point.error for p, point in model.points3D.items()}
    before = model.compute_mean_reprojection_error()
    model.update_point_3d_errors()  # COLMAP's own reprojection errors of the same points
    theirs = {p: point.error for p, point in model.points3D.items()}
    assert max(abs(ours[p] - theirs[p]) for p in ours) < 1e-3
    assert before < 2.0  # pixels (measured 1.1)
    median_before = np.median([p.error for p in model.points3D.values()])
    pycolmap.bundle_adjustment(model, pycolmap.BundleAdjustmentOptions())
    after = np.array([p.error for p in model.points3D.values()])
    # Refined: the median error 1.1 -> 0.29 px; 1 point of 10,682 (seen by two views close
    # together) slid along its rays past 4 px, as COLMAP's own filtering after BA expects.
    assert np.median(after) < 0.5 * median_before
    assert np.mean(after > 4.0) < 0.005
