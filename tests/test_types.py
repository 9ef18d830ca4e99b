"""The answer's poses as NumPy arrays beside their JSON lists."""

from __future__ import annotations

import json

import numpy as np

from visloc.types import CameraPose


def test_a_pose_reads_as_arrays_and_stays_plain_json():
    pose = np.eye(4)
    pose[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90 degrees about z
    pose[:3, 3] = [1.0, 2.0, 3.0]
    camera = CameraPose.of(pose, estimator="pnp", inliers=40, K=np.eye(3), camera="given")
    assert np.array_equal(camera.matrix, pose) and camera.matrix.shape == (4, 4)
    assert np.array_equal(camera.xyz, [1.0, 2.0, 3.0]) and camera.position == [1.0, 2.0, 3.0]
    assert np.allclose(camera.quaternion_wxyz, [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])
    assert np.array_equal(camera.rotation, pose[:3, :3])
    # The arrays are views for Python; the JSON keeps lists.
    assert json.loads(json.dumps(camera.__dict__))["camera_to_world"][0] == [0.0, -1.0, 0.0, 1.0]
