"""The TUM RGB-D layout: time association, and a TUM-format copy of RGB-D frames builds the
same map as the frames themselves (generated frames always; real 7-Scenes frames where the
shared data is)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.methods.test_asift3d import MAP_POSES
from tests.synthetic import RGBD_K, write_rgbd_frames
from visloc.engine import LocalExecutor
from visloc.errors import DatasetError
from visloc.io.layouts import read_dataset
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.io.layouts.tum import TumOptions, nearest
from visloc.mapping.build import build_map
from visloc.store import MapStore


def to_tum(frames: list[Path], root: Path, start: float = 100.0) -> Path:
    """A TUM-format copy of 7-Scenes frames: 30 Hz stamps, depth 5000 units a metre, one
    extra pose-less frame first (TUM's ground truth often starts late)."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb, depth, truth = ["# colour"], ["# depth"], ["# timestamp tx ty tz qx qy qz qw"]
    first = frames[0]
    rgb.append(f"{start - 1.0:.6f} rgb/early.png")
    cv2.imwrite(str(root / "rgb" / "early.png"), cv2.imread(str(first)))
    for k, colour in enumerate(frames):
        stamp = start + k / 30.0
        stem = colour.name.split(".")[0]
        cv2.imwrite(str(root / "rgb" / f"{stem}.png"), cv2.imread(str(colour)))
        millimetres = cv2.imread(str(colour.with_name(f"{stem}.depth.png")), cv2.IMREAD_UNCHANGED)
        tum_depth = np.where(millimetres == 65535, 0, millimetres.astype(np.uint32) * 5)
        cv2.imwrite(str(root / "depth" / f"{stem}.png"), tum_depth.clip(0, 65535).astype(np.uint16))
        pose = np.loadtxt(colour.with_name(f"{stem}.pose.txt"))
        q = Rotation.from_matrix(pose[:3, :3]).as_quat()
        rgb.append(f"{stamp:.6f} rgb/{stem}.png")
        depth.append(f"{stamp + 0.004:.6f} depth/{stem}.png")  # depth lags the colour a little
        truth.append(f"{stamp - 0.003:.6f} " + " ".join(f"{v:.9f}" for v in [*pose[:3, 3], *q]))
    for name, lines in (("rgb.txt", rgb), ("depth.txt", depth), ("groundtruth.txt", truth)):
        (root / name).write_text("\n".join(lines) + "\n")
    return root


def test_nearest_in_time():
    stamps = np.array([0.0, 1.0, 2.0, 3.0])
    assert nearest(stamps, np.array([0.01, 1.49, 1.51, 2.98, 5.0]), 0.05).tolist() == [
        0,
        -1,
        -1,
        3,
        -1,
    ]
    assert nearest(stamps, np.array([1.49, 1.51]), 0.5).tolist() == [1, 2]
    assert nearest(np.array([7.0]), np.array([7.01, 9.0]), 0.02).tolist() == [0, -1]
    assert nearest(np.zeros(0), np.array([1.0]), 1.0).tolist() == [-1]


def _maps_agree(seven, tum, pose_atol: float = 1e-6, point_atol: float = 1e-3) -> None:
    assert len(seven.images) == len(tum.images)
    for a, b in zip(seven.images, tum.images, strict=True):
        np.testing.assert_allclose(a.pose, b.pose, atol=pose_atol)
        fa, fb = seven.features[a.id], tum.features[b.id]
        np.testing.assert_array_equal(fa.keypoints, fb.keypoints)
        # Depth in other units, the same metres: the same world points.
        np.testing.assert_allclose(fa.points3d, fb.points3d, atol=point_atol, equal_nan=True)
    assert [p.name for p in seven.places] == [p.name for p in tum.places]


def _build(layout, root, options, db):
    with MapStore.open(str(db), create=True) as store, LocalExecutor(2) as executor:
        build_map(read_dataset(layout, root, options), store, executor, name="m")
        return store.load_map()


def test_a_tum_copy_builds_the_same_map(tmp_path):
    seven = write_rgbd_frames(tmp_path / "seven", MAP_POSES)
    frames = sorted((seven / "frames").glob("*.color.png"))
    tum = to_tum(frames, tmp_path / "tum")
    dataset = read_dataset(
        "tum", tum, TumOptions(fx=RGBD_K[0, 0], fy=RGBD_K[1, 1], cx=RGBD_K[0, 2], cy=RGBD_K[1, 2])
    )
    # The pose-less first frame is left out; every other one has its depth and pose.
    assert [r.name for r in dataset.images] == [f"rgb/{f.name.split('.')[0]}.png" for f in frames]
    assert all(r.depth_path is not None and r.depth_scale == 5000.0 for r in dataset.images)
    options = TumOptions(fx=RGBD_K[0, 0], fy=RGBD_K[1, 1], cx=RGBD_K[0, 2], cy=RGBD_K[1, 2])
    _maps_agree(
        _build("7scenes", seven, None, tmp_path / "a.db"),
        _build("tum", tum, options, tmp_path / "b.db"),
    )


def test_bad_tum_folders_are_refused(tmp_path):
    with pytest.raises(DatasetError, match=r"no rgb\.txt"):
        read_dataset("tum", tmp_path)
    (tmp_path / "rgb.txt").write_text("1.0 rgb/a.png extra\n")
    with pytest.raises(DatasetError, match="expected 2 columns"):
        read_dataset("tum", tmp_path)
    (tmp_path / "rgb.txt").write_text("1.0 rgb/a.png\n")
    (tmp_path / "groundtruth.txt").write_text("50.0 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetError, match="no colour frame has a pose"):
        read_dataset("tum", tmp_path)


@pytest.mark.data
def test_a_tum_copy_of_7scenes_frames_builds_the_same_map(shared_data, tmp_path):
    scene = shared_data / "7scenes-redkitchen"
    options = SevenScenesOptions(stride=40, until=400)
    frames = sorted((scene / "frames").glob("frame-*.color.jpg"))[0:400:40]
    tum = to_tum(frames, tmp_path / "tum")
    K = np.loadtxt(scene / "camera-intrinsics.txt")
    tum_options = TumOptions(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])
    # 7-Scenes' recorded rotations are scaled by ~0.9999; a quaternion is a pure rotation.
    _maps_agree(
        _build("7scenes", scene, options, tmp_path / "a.db"),
        _build("tum", tum, tum_options, tmp_path / "b.db"),
        pose_atol=2e-4,
        point_atol=5e-3,
    )
