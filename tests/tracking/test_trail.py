"""The trail: a constant-velocity alpha-beta filter over the posed frames, restarted at a
gap or a jump, carried in the stream's state."""

from __future__ import annotations

import numpy as np
import pytest

from visloc.tracking.state import TrackState
from visloc.tracking.trail import Trail, follow


def test_a_steady_walk_is_followed_and_noise_halved():
    trail = follow(None, np.array([0.0, 0, 0]), None, gain=0.5, max_speed=3.0)
    assert trail.position.tolist() == [0, 0, 0] and trail.velocity.tolist() == [0, 0, 0]
    # 1 m/s along x, a frame every 0.1 s: alpha 0.5, beta 0.5² / 1.5 = 1/6.
    after = follow(trail, np.array([0.1, 0, 0]), 0.1, gain=0.5, max_speed=3.0)
    np.testing.assert_allclose(after.position, [0.05, 0, 0])
    np.testing.assert_allclose(after.velocity, [0.1 / 6 / 0.1, 0, 0])
    # Walked on, the filter locks onto the speed: no lag once it has.
    for k in range(2, 80):
        after = follow(after, np.array([0.1 * k, 0, 0]), 0.1, gain=0.5, max_speed=3.0)
    np.testing.assert_allclose(after.position, [7.9, 0, 0], atol=1e-6)
    np.testing.assert_allclose(after.velocity, [1.0, 0, 0], atol=1e-6)
    # A measurement 4 cm off: the trail moves half of it.
    off = follow(after, np.array([8.0, 0.04, 0]), 0.1, gain=0.5, max_speed=3.0)
    np.testing.assert_allclose(off.position, [8.0, 0.02, 0], atol=1e-6)
    # Gain 1 is the raw positions.
    assert follow(after, np.array([8.0, 0.04, 0]), 0.1, gain=1.0, max_speed=3.0).position[1] == (
        pytest.approx(0.04)
    )


def test_a_gap_or_a_jump_restarts_the_trail():
    walking = Trail(np.array([1.0, 0, 0]), np.array([1.0, 0, 0]))
    assert follow(walking, None, 0.1, gain=0.5, max_speed=3.0) is None
    # 5 m in 0.1 s is no walk: the trail starts again where the camera now is.
    jumped = follow(walking, np.array([6.0, 0, 0]), 0.1, gain=0.5, max_speed=3.0)
    assert jumped.position.tolist() == [6, 0, 0] and jumped.velocity.tolist() == [0, 0, 0]
    # Without timestamps a step is a frame, and nothing is a jump.
    stepped = follow(walking, np.array([6.0, 0, 0]), None, gain=0.5, max_speed=3.0)
    np.testing.assert_allclose(stepped.position, [4.0, 0, 0])


def test_the_trail_travels_with_the_state():
    state = TrackState(np.full((11, 3), 1 / 33, np.float32))
    state.trail = Trail(np.array([1.0, 2, 3]), np.array([0.1, 0, -0.1]))
    again = TrackState.from_json(state.to_json(), 3)
    np.testing.assert_allclose(again.trail.position, [1, 2, 3])
    np.testing.assert_allclose(again.trail.velocity, [0.1, 0, -0.1])
    assert TrackState.from_json({**state.to_json(), "trail": None}, 3).trail is None
    with pytest.raises(Exception, match="trail"):
        TrackState.from_json({**state.to_json(), "trail": [1, 2]}, 3)
