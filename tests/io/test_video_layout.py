"""The ``video`` layout: frames sampled by stride or by time, written once as files, a camera
from --focal or a file, and truth by video time from a TUM trajectory or a CSV."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from tests.io.test_video import grey_frames, write_video
from visloc.config import apply_overrides
from visloc.errors import DatasetError, NotFoundError, OptionError
from visloc.io.layouts import get_reader
from visloc.io.layouts.base import NO_CAMERA

READER = get_reader("video")


def options(*assignments):
    return apply_overrides(READER.options, list(assignments))


@pytest.fixture
def walk(tmp_path):
    path = tmp_path / "walk.avi"
    write_video(path, grey_frames(20), fps=10)
    return path


def test_frames_by_stride_or_by_seconds_are_written_beside_the_video(walk):
    data = READER.read(walk, options("stride=3", "offset=2"))
    names = [r.name for r in data.images]
    assert names == [f"walk_frame_{k:06d}.jpg" for k in range(2, 20, 3)]
    folder = walk.with_name("walk.avi.frames")
    assert all(r.path.parent == folder and r.path.is_file() for r in data.images)
    # The files hold the frames themselves: the grey level rises 10 a frame.
    assert cv2.imread(str(data.images[1].path)).mean() == pytest.approx(50, abs=3)
    assert [r.sequence_index for r in data.images] == list(range(6))
    assert data.place_policy == "sequence" and data.notes == [NO_CAMERA]
    assert data.images[0].intrinsics is None
    timed = READER.read(walk, options("every_seconds=0.5"))
    assert [r.name for r in timed.images] == [f"walk_frame_{k:06d}.jpg" for k in (0, 5, 10, 15)]


def test_the_camera_from_a_focal_length_or_a_file(walk, tmp_path):
    K = READER.read(walk, options("focal=100")).images[0].intrinsics
    assert K.tolist() == [[100, 0, 32], [0, 100, 24], [0, 0, 1]]  # 64x48 frames
    text = tmp_path / "K.txt"
    np.savetxt(text, [[90, 0, 31], [0, 91, 23], [0, 0, 1]])
    data = READER.read(walk, options(f"camera={json.dumps(str(text))}"))
    assert data.images[0].intrinsics[1, 1] == 91 and data.notes == []
    as_json = tmp_path / "camera.json"
    as_json.write_text(json.dumps({"fx": 80, "fy": 81, "cx": 30, "cy": 20}))
    K = READER.read(walk, options(f"camera={json.dumps(str(as_json))}")).images[0].intrinsics
    assert K.tolist() == [[80, 0, 30], [0, 81, 20], [0, 0, 1]]


def test_bad_videos_and_options_are_named(walk, tmp_path):
    with pytest.raises(NotFoundError, match="no video"):
        READER.read(tmp_path / "absent.avi", READER.options)
    with pytest.raises(DatasetError, match="is a folder"):
        READER.read(tmp_path, READER.options)
    with pytest.raises(OptionError, match="not both"):
        READER.read(walk, options("stride=2", "every_seconds=1"))
    with pytest.raises(OptionError, match="not both"):
        READER.read(walk, options("focal=100", 'camera="K.txt"'))
    with pytest.raises(OptionError, match="max_frames"):
        READER.read(walk, options("max_frames=5"))
    with pytest.raises(OptionError, match="every_seconds"):
        options("every_seconds=0")
    broken = tmp_path / "camera.json"
    broken.write_text('{"fx": 80}')
    with pytest.raises(DatasetError, match="fx, fy, cx, cy"):
        READER.read(walk, options(f"camera={json.dumps(str(broken))}"))
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where the frames folder would go")
    with pytest.raises(DatasetError, match=r"layout\.frames"):
        READER.read(walk, options(f"frames={json.dumps(str(blocked))}"))
    with pytest.raises(OptionError, match="--truth"):
        READER.queries(walk, READER.options, None)


def test_truth_by_time_from_a_csv_holds_until_the_next_row(walk, tmp_path):
    truth = tmp_path / "truth.csv"
    truth.write_text("time,place,matching_refs\n0.45,hall,a.jpg b.jpg\n1.0,lab,\n")
    queries = READER.queries(walk, options("stride=2"), truth)
    # The frames at 0.0, 0.2 and 0.4 s, before the first row, have no truth: left out.
    assert [q.name for q in queries][:3] == ["walk_frame_000006.jpg", "walk_frame_000008.jpg",
                                             "walk_frame_000010.jpg"]  # fmt: skip
    assert [q.truth_place for q in queries] == ["hall"] * 2 + ["lab"] * 5
    assert queries[0].truth_images == {"a.jpg", "b.jpg"} and queries[-1].truth_images == set()
    assert [q.timestamp for q in queries][:2] == pytest.approx([0.6, 0.8])
    wrong = tmp_path / "wrong.csv"
    wrong.write_text("query,matching_refs\nx,y\n")
    with pytest.raises(DatasetError, match="header"):
        READER.queries(walk, READER.options, wrong)


def test_truth_poses_from_a_tum_trajectory_nearest_in_time(walk, tmp_path):
    truth = tmp_path / "truth.txt"
    truth.write_text("# t tx ty tz qx qy qz qw\n0.5 1 2 3 0 0 0 1\n1.205 4 5 6 0 0 0 1\n")
    queries = READER.queries(walk, READER.options, truth)
    assert [q.name for q in queries] == ["walk_frame_000005.jpg", "walk_frame_000012.jpg"]
    assert queries[1].pose[:3, 3].tolist() == [4, 5, 6] and queries[1].timestamp == 1.2
    far = tmp_path / "far.txt"
    far.write_text("30 1 2 3 0 0 0 1\n")
    with pytest.raises(DatasetError, match="no sampled frame"):
        READER.queries(walk, READER.options, far)


def test_a_truncated_video_keeps_its_frames_and_says_so(tmp_path):
    whole = tmp_path / "whole.avi"
    write_video(whole, grey_frames(20), fps=10)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size * 3 // 4])  # past the header
    data = READER.read(cut, READER.options)
    assert 0 < len(data.images) < 20
    assert any("ends after" in note and "of the 20 frames" in note for note in data.notes)
    assert not any("ends after" in note for note in READER.read(whole, READER.options).notes)
