"""The tracking state's motion model and its JSON, exactly, on generated poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visloc.errors import OptionError
from visloc.tracking import TrackState
from visloc.tracking.belief import SPEEDS
from visloc.tracking.state import state_bytes


def _pose(rotvec: list[float], centre: list[float]) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    pose[:3, 3] = centre
    return pose


def _state(n_images: int = 4) -> TrackState:
    return TrackState(np.full((len(SPEEDS), n_images), 0.1, np.float32))


def test_the_next_pose_is_predicted_by_constant_velocity():
    state = _state()
    assert state.predicted is None  # no posed frame yet
    first = _pose([0.0, 0.1, 0.0], [0.0, 0.0, 0.0])
    second = _pose([0.0, 0.15, 0.0], [0.1, 0.0, 0.02])
    once = state.posed(first)
    assert np.array_equal(once.predicted, first) and once.motion is None
    twice = once.posed(second)
    # The step from the first to the second, taken once more from the second.
    step = np.linalg.inv(first) @ second
    assert np.allclose(twice.predicted, second @ step)
    assert np.allclose(twice.motion, step)
    # A frame without a pose forgets the motion: no prediction from a stale pose.
    assert twice.posed(None).predicted is None


def test_the_poses_round_trip_through_json_and_old_states_still_load():
    state = _state().posed(_pose([0.1, 0, 0], [1, 2, 3])).posed(_pose([0.2, 0, 0], [1, 2, 4]))
    again = TrackState.from_json(state.to_json(), 4)
    assert np.array_equal(again.pose, state.pose) and np.array_equal(again.motion, state.motion)
    assert state.nbytes == state_bytes(4)
    saved = state.to_json()
    older = {k: v for k, v in saved.items() if k not in ("pose", "motion")}
    assert TrackState.from_json(older, 4).predicted is None
    for bad in ([1.0] * 15, [float("nan")] * 16, "x"):
        with pytest.raises(OptionError, match="not a tracking state"):
            TrackState.from_json({**saved, "pose": bad}, 4)
