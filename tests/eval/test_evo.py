"""Our trajectory files as evo's users read them: a kitchen stream tracked at stride 4, its
poses.tum against the 7-Scenes ground truth through evo's own association by timestamp, gives
back visloc's own median position error (the stream's position as the timestamp paired the
wrong frames: 0.318 m against 0.032 m)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.test_cli import assert_clean_failure, visloc

evo_sync = pytest.importorskip("evo.core.sync", reason="evo (the test extra) is not installed")
from evo.core import metrics  # noqa: E402
from evo.tools import file_interface  # noqa: E402

pytestmark = pytest.mark.data


def _ground_truth_tum(scene, path):
    """Every 7-Scenes frame's pose, stamped by its frame number."""
    lines = []
    for pose_file in sorted((scene / "frames").glob("frame-*.pose.txt")):
        number = int(pose_file.name.split("-")[1].split(".")[0])
        pose = np.loadtxt(pose_file)
        q = Rotation.from_matrix(pose[:3, :3]).as_quat()
        lines.append(f"{number} " + " ".join(f"{v:.9f}" for v in [*pose[:3, 3], *q]))
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def kitchen_map(shared_data, tmp_path_factory):
    """A sparse map of the kitchen's first half: every 40th of frames 0-399."""
    db = str(tmp_path_factory.mktemp("evo") / "map.db")
    built = visloc(
        "map", "build", str(shared_data / "7scenes-redkitchen"), "--layout", "7scenes",
        "--stride", "40", "--until", "400", "--db", db, "--name", "k",
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    return db


def _ape_median(truth_file, estimated_file):
    """evo's median translation APE of a track against the truth, paired by evo itself."""
    truth = file_interface.read_tum_trajectory_file(str(truth_file))
    track = file_interface.read_tum_trajectory_file(str(estimated_file))
    truth, track = evo_sync.associate_trajectories(truth, track, max_diff=0.01)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((truth, track))
    return track.num_poses, ape.get_statistic(metrics.StatisticsType.median)


def test_evo_pairs_a_strided_track_with_the_ground_truth_by_its_timestamps(
    shared_data, kitchen_map, tmp_path
):
    scene = shared_data / "7scenes-redkitchen"
    db = kitchen_map
    report = tmp_path / "report"
    run = visloc(
        "eval", "track", "--db", db, "--map", "k", "--layout", "7scenes", "--queries",
        str(scene), "--stride", "4", "--offset", "402", "--no-kidnap", "--report", str(report),
        "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    measured = json.loads(run.stdout)
    assert measured["timestamps"]["visloc-track"] == "frame number"
    ours = measured["methods"]["visloc-track"]["pose_position_error_median_m"]
    estimated = report / "visloc-track" / "poses.tum"
    assert "# timestamps: frame number" in estimated.read_text()
    _ground_truth_tum(scene, tmp_path / "truth.tum")
    paired, median = _ape_median(tmp_path / "truth.tum", estimated)
    assert paired >= 80  # of 100 frames (measured 85 on this sparse map)
    assert median == pytest.approx(ours, abs=1e-6)
    # The map's own camera poses, exported the same way, are the ground truth's frames.
    exported = visloc("map", "export", "--db", db, "--map", "k", "--tum", str(tmp_path / "m.tum"))
    assert exported.returncode == 0, exported.stderr
    mapped = file_interface.read_tum_trajectory_file(str(tmp_path / "m.tum"))
    assert mapped.timestamps.tolist() == [float(k) for k in range(0, 400, 40)]
    truth_again = file_interface.read_tum_trajectory_file(str(tmp_path / "truth.tum"))
    truth_again, mapped = evo_sync.associate_trajectories(truth_again, mapped, max_diff=0.01)
    same = metrics.APE(metrics.PoseRelation.translation_part)
    same.process_data((truth_again, mapped))
    assert same.get_statistic(metrics.StatisticsType.max) < 1e-6


def test_a_video_scored_against_a_tum_truth_pairs_by_video_time(shared_data, kitchen_map, tmp_path):
    """The kitchen's second half filmed (every 8th frame at 10 frames a second), its truth a
    TUM trajectory in video time: ``eval track --layout video`` times its poses by the video,
    so evo pairs them with that truth and gets visloc's median back."""
    from tests.io.test_video import write_video

    frames = sorted((shared_data / "7scenes-redkitchen" / "frames").glob("frame-*.color.jpg"))
    chosen = frames[402:800:8]
    write_video(tmp_path / "second.avi", [cv2.imread(str(p))[:, :, ::-1] for p in chosen], 10)
    lines = []
    for k, colour in enumerate(chosen):
        pose = np.loadtxt(str(colour).replace(".color.jpg", ".pose.txt"))
        q = Rotation.from_matrix(pose[:3, :3]).as_quat()
        lines.append(f"{k / 10:.3f} " + " ".join(f"{v:.9f}" for v in [*pose[:3, 3], *q]))
    truth = tmp_path / "truth.tum"
    truth.write_text("\n".join(lines) + "\n")
    report = tmp_path / "report"
    run = visloc(
        "eval", "track", "--db", kitchen_map, "--map", "k", "--layout", "video",
        "--queries", str(tmp_path / "second.avi"), "--truth", str(truth), "--no-kidnap",
        "--report", str(report), "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    measured = json.loads(run.stdout)
    assert measured["timestamps"]["visloc-track"] == "recording"
    tracked = measured["methods"]["visloc-track"]
    assert tracked["queries"] == len(chosen)
    paired, median = _ape_median(truth, report / "visloc-track" / "poses.tum")
    assert paired >= 0.7 * len(chosen)
    assert median == pytest.approx(tracked["pose_position_error_median_m"], abs=1e-6)
    assert median < 0.1
    # The frames' camera given (--focal): the map's own 585 px poses them alike; a wrong one
    # does not, and no focal length at all is refused.
    same = visloc(
        "eval", "track", "--db", kitchen_map, "--map", "k", "--layout", "video",
        "--queries", str(tmp_path / "second.avi"), "--truth", str(truth), "--no-kidnap",
        "--focal", "585", "--report", str(tmp_path / "again"), "--json",
    )  # fmt: skip
    assert same.returncode == 0, same.stderr
    again = json.loads(same.stdout)["methods"]["visloc-track"]
    assert again["pose_position_error_median_m"] == tracked["pose_position_error_median_m"]
    refused = visloc(
        "eval", "track", "--db", kitchen_map, "--layout", "video", "--queries",
        str(tmp_path / "second.avi"), "--truth", str(truth), "--focal", "0",
    )  # fmt: skip
    assert_clean_failure(refused, 2, "--focal")


def test_eval_queries_takes_the_queries_camera(shared_data, kitchen_map, tmp_path):
    """``eval queries --focal``: the map's own camera (585 px) answers as the default does, a
    wrong one poses the same frames elsewhere, and none at all is refused."""
    scene = str(shared_data / "7scenes-redkitchen")
    common = ["eval", "queries", "--db", kitchen_map, "--map", "k", "--layout", "7scenes",
              "--queries", scene, "--stride", "100", "--offset", "402", "--method", "visloc",
              "--json"]  # fmt: skip
    medians = []
    for k, focal in enumerate([None, "585", "300"]):
        extra = [] if focal is None else ["--focal", focal]
        run = visloc(*common, *extra, "--report", str(tmp_path / f"r{k}"))
        assert run.returncode == 0, run.stderr
        found = json.loads(run.stdout)["methods"]["visloc"]
        medians.append(found.get("pose_position_error_median_m"))
    assert medians[0] is not None and medians[1] == medians[0] and medians[2] != medians[0]
    assert_clean_failure(visloc(*common, "--focal", "0"), 2, "--focal")
