"""``visloc track`` and ``visloc eval track`` through the real command line on the corridor."""

from __future__ import annotations

import json
import shutil

import cv2
import pytest

from tests.test_cli import assert_clean_failure, visloc

pytestmark = pytest.mark.data


@pytest.fixture(scope="module")
def corridor_map(shared_data, tmp_path_factory):
    root = tmp_path_factory.mktemp("track-cli")
    db = root / "map.db"
    ref = shared_data / "corridor" / "ref"
    run = visloc("map", "build", str(ref), "--layout", "sequence", "--db", str(db), "--name", "c")
    assert run.returncode == 0, run.stderr
    return root, db


def test_track_writes_an_answer_per_frame_and_goes_on_past_a_bad_one(
    corridor_map, shared_data, tmp_path
):
    _, db = corridor_map
    frames = tmp_path / "frames"
    frames.mkdir()
    for path in sorted((shared_data / "corridor" / "query").glob("*.jpg"))[:20]:
        shutil.copy(path, frames / path.name)
    (frames / "0000007.jpg").write_bytes(b"\xff\xd8 truncated")
    out = tmp_path / "out"
    run = visloc("track", str(frames), "--db", str(db), "--map", "c", "--out", str(out), "--json")
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert data["frames"] == 20
    statuses = [a["status"] for a in data["answers"]]
    assert statuses[7] == "error" and "0000007" in data["answers"][7]["error"]
    assert statuses[0] == "initializing" and "localized" in statuses[8:]
    lines = (out / "frames.jsonl").read_text().splitlines()
    assert [json.loads(line)["status"] for line in lines] == statuses
    # Each frame names its image, and the trajectory is timed by the names' frame numbers.
    assert [json.loads(line)["image"] for line in lines][:2] == ["0000000.jpg", "0000001.jpg"]
    assert data["timestamps"] == "file name"
    assert (out / "queries.csv").read_text().count("\n") == 21
    assert (out / "poses.tum").exists()


def test_track_refuses_bad_input_in_one_line(corridor_map, tmp_path):
    _, db = corridor_map
    assert_clean_failure(visloc("track", str(tmp_path / "no"), "--db", str(db)), 4, "no dataset")
    bad = visloc("track", str(tmp_path), "--db", str(db), "--set", "tracking.window=-1")
    assert_clean_failure(bad, 2, "tracking.window")
    assert_clean_failure(
        visloc("track", str(tmp_path), "--db", str(db), "--layout", "colmap"), 2, "--layout"
    )


def test_eval_track_reports_the_stream_beside_single_frames(corridor_map, shared_data):
    root, db = corridor_map
    corridor = shared_data / "corridor"
    distractors = root / "others"
    distractors.mkdir()
    for path in sorted((shared_data / "distractors").glob("*.jpg"))[::200][:30]:
        shutil.copy(path, distractors / path.name)
    run = visloc(
        "eval", "track", "--db", str(db), "--map", "c",
        "--queries", str(corridor / "query"), "--truth", str(corridor / "ground_truth.csv"),
        "--distractors", str(distractors), "--report", str(root / "report"), "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    methods = json.loads(run.stdout)["methods"]
    single, tracked = methods["visloc"], methods["visloc-track"]
    # Floors under what the tracker reached (docs/results.md §12): 0.847 / 0.757 / 0.952
    # against single frames' 0.784 / 0.099 / 0.909.
    assert tracked["recall_at_1"] >= 0.80 > single["recall_at_1"] - 0.05
    assert tracked["localized_share"] >= 0.6 > single["localized_share"] + 0.3
    assert tracked["precision_when_localized"] >= 0.92
    assert tracked["off_map_localized"] == 0
    assert tracked["kidnap_recovery_frames"] is not None
    assert (root / "report" / "visloc-track" / "queries.jsonl").exists()
    assert (root / "report" / "report.html").exists()


def test_track_follows_a_video_and_refuses_one_it_cannot_open(corridor_map, shared_data, tmp_path):
    from tests.io.test_video import write_video

    _, db = corridor_map
    frames = sorted((shared_data / "corridor" / "query").glob("*.jpg"))[:24]
    rgb = [cv2.imread(str(p))[:, :, ::-1] for p in frames]
    video = tmp_path / "walk.avi"
    write_video(video, rgb, fps=10)
    out = tmp_path / "out"
    run = visloc(
        "track", str(video), "--layout", "video", "--fps", "5",
        "--db", str(db), "--map", "c", "--out", str(out), "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert data["frames"] == 12
    stamps = [a["timestamp"] for a in data["answers"]]
    assert stamps == pytest.approx([k / 5 for k in range(12)])
    assert "localized" in [a["status"] for a in data["answers"]]
    rows = (out / "queries.csv").read_text().splitlines()
    assert rows[1].startswith("frame-000000,") and rows[2].startswith("frame-000002,")
    # Or every 2nd frame from the 4th, as a video map is sampled.
    strided = visloc(
        "track", str(video), "--layout", "video", "--stride", "2", "--offset", "4",
        "--db", str(db), "--map", "c", "--out", str(tmp_path / "strided"), "--json",
    )  # fmt: skip
    assert strided.returncode == 0, strided.stderr
    names = [a["image"] for a in json.loads(strided.stdout)["answers"]]
    assert names == [f"frame-{k:06d}" for k in range(4, 24, 2)]
    both = visloc("track", str(video), "--layout", "video", "--fps", "5", "--stride", "2",
                  "--db", str(db), "--map", "c")  # fmt: skip
    assert_clean_failure(both, 2, "not both")
    broken = tmp_path / "broken.avi"
    broken.write_bytes(b"RIFF not really a video")
    failed = visloc("track", str(broken), "--layout", "video", "--db", str(db), "--map", "c")
    assert_clean_failure(failed, 3, "not a video")
    odd = visloc("track", str(tmp_path), "--fps", "5", "--db", str(db), "--map", "c")
    assert_clean_failure(odd, 2, "--fps")


def test_a_filmed_walk_is_mapped_and_a_second_walk_scored_by_time(shared_data, tmp_path):
    """The corridor's two passes as videos: one mapped (``map build --layout video``), the
    other tracked against it with its truth by time (``eval track --layout video``)."""
    from tests.io.test_video import write_video

    corridor = shared_data / "corridor"
    for name in ("ref", "query"):
        frames = sorted((corridor / name).glob("*.jpg"))
        write_video(tmp_path / f"{name}.avi", [cv2.imread(str(p))[:, :, ::-1] for p in frames], 10)
    db = str(tmp_path / "video.db")
    built = visloc(
        "map", "build", str(tmp_path / "ref.avi"), "--layout", "video", "--every-seconds", "0.1",
        "--db", db,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    assert "map ref:" in built.stdout and "111 images" in built.stdout
    assert "no camera intrinsics" in built.stdout  # 2-D is fine; a camera would need --focal
    # The second pass's truth by time: query k at k/10 s shows the references k-2 .. k+2.
    rows = ["time,matching_refs"]
    for line in (corridor / "ground_truth.csv").read_text().splitlines()[1:]:
        query, refs = line.split(",")
        names = " ".join(f"ref_frame_{int(r[:-4]):06d}.jpg" for r in refs.split())
        rows.append(f"{int(query[:-4]) / 10},{names}")
    (tmp_path / "truth.csv").write_text("\n".join(rows) + "\n")
    report = tmp_path / "report"
    run = visloc(
        "eval", "track", "--db", db, "--layout", "video", "--queries", str(tmp_path / "query.avi"),
        "--truth", str(tmp_path / "truth.csv"), "--no-kidnap", "--report", str(report), "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    measured = json.loads(run.stdout)
    tracked = measured["methods"]["visloc-track"]
    assert tracked["queries"] == 111 and measured["timestamps"]["visloc-track"] == "recording"
    # The floors of the same walk as image folders (above); as videos (frames compressed
    # twice) it measured 0.901 / 0.784 / 0.989.
    assert tracked["recall_at_1"] >= 0.80
    assert tracked["localized_share"] >= 0.6
    assert tracked["precision_when_localized"] >= 0.92
    assert (
        (report / "visloc-track" / "queries.csv")
        .read_text()
        .splitlines()[2]
        .startswith("query_frame_000001.jpg,")
    )
    refused = visloc("eval", "track", "--db", db, "--layout", "video", "--queries", str(tmp_path))
    assert_clean_failure(refused, 2, "--truth")


def test_track_reads_a_bags_image_topic(shared_data, tmp_path):
    import numpy as np

    from tests.io.test_rosbag import write_bag

    scene = shared_data / "7scenes-redkitchen"
    db = tmp_path / "kitchen.db"
    built = visloc(
        "map", "build", str(scene), "--layout", "7scenes", "--stride", "40", "--until", "400",
        "--db", str(db), "--name", "k",
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    frames = sorted((scene / "frames").glob("frame-*.color.jpg"))[400:800:40]
    K = np.loadtxt(scene / "camera-intrinsics.txt")
    bag = write_bag(frames, K, tmp_path / "walk", ros1=False, compressed=True)
    topic, written = "layout.image_topic=/camera/color", f"layout.frames={tmp_path / 'f'}"
    run = visloc(
        "track", str(bag), "--layout", "rosbag", "--db", str(db), "--map", "k",
        "--set", topic, "--set", written, "--out", str(tmp_path / "out"), "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    answers = data["answers"]
    assert len(answers) == 10
    # The trajectory is timed by the bag's own stamps (10 Hz), not by the frames' positions.
    assert data["timestamps"] == "recording"
    tum = (tmp_path / "out" / "poses.tum").read_text().splitlines()
    stamps = np.array([float(line.split()[0]) for line in tum if not line.startswith("#")])
    # write_bag stamps frame k at 1000 + k / 10 s.
    tenths = (stamps - 1000.0) * 10.0
    assert len(stamps) >= 6 and stamps[0] >= 1000.0
    assert np.allclose(tenths, np.round(tenths), atol=1e-3)
    assert sum(a["status"] == "localized" for a in answers) >= 7
    assert sum(a["camera_pose"] is not None for a in answers) >= 6
    unknown = visloc("track", str(bag), "--layout", "rosbag", "--db", str(db), "--map", "k",
                     "--set", "layout.no_such=1")  # fmt: skip
    assert_clean_failure(unknown, 2, "no_such")


def test_eval_track_checks_its_inputs_before_searching(corridor_map, shared_data, tmp_path):
    _, db = corridor_map
    corridor = shared_data / "corridor"
    run = visloc(
        "eval", "track", "--db", str(db), "--map", "c", "--queries", str(corridor / "query"),
        "--truth", str(corridor / "ground_truth.csv"), "--distractors", str(tmp_path / "none"),
        "--report", str(tmp_path / "r"),
    )  # fmt: skip
    assert_clean_failure(run, 4, "no dataset folder")
    assert not (tmp_path / "r").exists()
