"""Poses out: the TUM trajectory, COLMAP images.txt and per-query rows hold exactly the
estimated poses (read back and compared)."""

from __future__ import annotations

import csv
import json

import numpy as np
from scipy.spatial.transform import Rotation

from tests.synthetic import look_pose
from visloc.eval.poses_out import trajectory_time, write_poses
from visloc.eval.queries import QueryOutcome


def _outcome(name, pose, **extra):
    return QueryOutcome(name, "localized", 1.0, [True], "p", "v.png", 12.5, pose=pose, **extra)


def test_the_written_poses_read_back_exactly(tmp_path):
    first = look_pose((1.0, 2.0, 3.0), 30.0)
    second = look_pose((-0.5, 0.0, 0.25), -80.0)
    outcomes = [
        _outcome("rgb/1305031102.175304.png", first, inliers=40, pose_position_error_m=0.02),
        QueryOutcome("none.png", "not_found", 0.0, [], None, None, 9.0),
        _outcome("rgb/1305031102.211214.png", second, inliers=12),
    ]
    paths = write_poses(outcomes, tmp_path / "out")
    tum = [
        line.split() for line in paths["tum"].read_text().splitlines() if not line.startswith("#")
    ]
    assert [float(row[0]) for row in tum] == [1305031102.175304, 1305031102.211214]
    for row, pose in zip(tum, (first, second), strict=True):
        values = np.array(row[1:], float)
        np.testing.assert_allclose(values[:3], pose[:3, 3], atol=1e-9)
        np.testing.assert_allclose(
            Rotation.from_quat(values[3:]).as_matrix(), pose[:3, :3], atol=1e-8
        )
    colmap = [
        line.split()
        for line in paths["colmap"].read_text().splitlines()
        if line and not line.startswith("#")
    ]
    assert [row[0] for row in colmap] == ["1", "2"] and colmap[1][-1] == "rgb/1305031102.211214.png"
    qw, qx, qy, qz, tx, ty, tz = (float(v) for v in colmap[1][1:8])
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
    world_to_camera[:3, 3] = [tx, ty, tz]
    np.testing.assert_allclose(np.linalg.inv(world_to_camera), second, atol=1e-8)
    with paths["csv"].open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["status"] for r in rows] == ["localized", "not_found", "localized"]
    assert (
        rows[0]["inliers"] == "40"
        and rows[1]["tx"] == ""
        and rows[0]["pose_position_error_m"] == "0.02"
    )
    lines = [json.loads(line) for line in paths["jsonl"].read_text().splitlines()]
    assert lines[1]["tx"] is None and lines[2]["inliers"] == 12
    assert (
        abs(
            lines[0]["qw"] ** 2
            + lines[0]["qx"] ** 2
            + lines[0]["qy"] ** 2
            + lines[0]["qz"] ** 2
            - 1
        )
        < 1e-12
    )


def test_timestamps_from_the_recording_the_name_the_frame_number_or_the_position():
    assert trajectory_time("clip.mp4@12", 3, recorded=0.4) == (0.4, "recording")
    assert trajectory_time("rgb/1305031102.175304.png", 3) == (1305031102.175304, "file name")
    assert trajectory_time("42.jpg", 0) == (42.0, "file name")
    # 7-Scenes: the frame number, whatever the stride (the position paired the wrong frames).
    assert trajectory_time("frames/frame-000010.color.jpg", 3) == (10.0, "frame number")
    assert trajectory_time("nan.jpg", 7) == (7.0, "position")
    assert trajectory_time("kitchen.jpg", 7, recorded=float("nan")) == (7.0, "position")
