"""The tracker's filter on small generated beliefs: exact moves, updates and estimates."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from visloc.tracking.belief import (
    SPEEDS,
    TrackingOptions,
    estimate,
    log_likelihood,
    pace_weights,
    predict,
    speeds,
    uniform_belief,
    update,
    verify_rate,
)
from visloc.types import FrameEvidence

STILL = dataclasses.replace(
    TrackingOptions(), persistence=1.0, spread=0.05, teleport=0.0, leave=0.0, enter=0.0
)


def point_belief(n_images: int, image: int, speed: float) -> np.ndarray:
    """All belief on one image at one speed."""
    belief = np.zeros((len(SPEEDS), n_images))
    belief[int(np.flatnonzero(np.isclose(speeds(STILL), speed))[0]), image] = 1.0
    return belief


def test_a_held_pace_moves_the_belief_that_many_images_a_frame():
    belief, off = point_belief(20, 3, 1.0), 0.0
    for _ in range(4):
        belief, off = predict(belief, off, STILL)
    assert estimate(belief, off, STILL).image == 7
    assert belief.sum() + off == pytest.approx(1.0)


def test_a_fractional_pace_moves_by_interpolation():
    belief, _ = predict(point_belief(20, 3, 0.5), 0.0, STILL)
    per_image = belief.sum(axis=0)
    assert per_image[3] == pytest.approx(0.5, abs=1e-3)
    assert per_image[4] == pytest.approx(0.5, abs=1e-3)


def test_prediction_keeps_the_mass_and_feeds_not_in_this_map():
    options = dataclasses.replace(TrackingOptions(), leave=0.1, enter=0.0, teleport=0.0)
    belief, off = uniform_belief(len(SPEEDS), 10)
    belief, off = predict(belief, off, options)
    assert off == pytest.approx(0.1)
    assert belief.sum() + off == pytest.approx(1.0)


def evidence(ids, votes, inliers, floor=12):
    votes = np.array(votes, float)
    return FrameEvidence(np.array(ids), votes, votes, np.array(inliers), floor)


def test_the_likelihood_weighs_votes_and_inliers_above_the_floor():
    options = dataclasses.replace(TrackingOptions(), vote_weight=0.5, inlier_weight=0.2)
    seen = evidence([10, 11, 12], [4.0, 0.0, 100.0], [20, -1, 5])
    per_image, off = log_likelihood(seen, {10: 0, 11: 1, 12: 2}, 4, options)
    expected = [0.5 * 4 + 0.2 * 8, 0.0, 0.5 * 30, 0.0]  # the vote capped at 30; 5 < floor
    assert per_image == pytest.approx(expected)
    # One image verified above the floor: a frame of another building rarely does that
    # (0.01), this stream's frames half the time (the rate given).
    assert off == pytest.approx(0.5 * np.quantile([4.0, 0.0, 30.0], 0.9) + np.log(0.01 / 0.5))
    silent = evidence([10], [4.0], [3])
    _, off = log_likelihood(silent, {10: 0}, 4, options, on_map_verify=0.9)
    assert off == pytest.approx(0.5 * 4.0 + np.log(0.99 / 0.1))


def test_the_stream_verification_rate_is_laplaces_estimate_within_bounds():
    assert verify_rate(0, 0) == pytest.approx(0.5)
    assert verify_rate(9, 10) == pytest.approx(10 / 12)
    assert verify_rate(1000, 1000) == pytest.approx(0.99)


def test_evidence_concentrates_the_belief_and_unknown_images_are_ignored():
    belief, off = uniform_belief(len(SPEEDS), 5)
    per_image, off_log = log_likelihood(
        evidence([7, 99], [20.0, 50.0], [40, 40]), {7: 2}, 5, TrackingOptions()
    )
    belief, off = update(belief, off, per_image, off_log)
    found = estimate(belief, off, dataclasses.replace(TrackingOptions(), window=0))
    assert found.image == 2
    assert found.mass > 0.99


def test_a_frame_weaker_than_its_background_moves_belief_off_the_map():
    belief, off = uniform_belief(len(SPEEDS), 5)
    belief, off = 0.5 * belief, 0.5
    belief, off = update(belief, off, np.zeros(5), 3.0)
    assert off == pytest.approx(np.exp(3) / (np.exp(3) + 1))


def test_odometry_picks_the_pace_either_way_along_the_map():
    weights = pace_weights(STILL, 1.0)  # speeds -2 ... 2 map images a frame
    assert weights[np.argmax(weights)] == pytest.approx(1.0)
    assert {float(abs(v)) for v in speeds(STILL)[weights > 0.5]} == {1.0}
    belief = np.zeros((len(SPEEDS), 20))
    belief[:, 10] = 1.0 / len(SPEEDS)  # at image 10, any pace
    moved, _ = predict(belief, 0.0, STILL, pace=1.0)
    per_image = moved.sum(axis=0)
    assert per_image[9] + per_image[11] > 0.9 and per_image[9] == pytest.approx(per_image[11])
    assert moved.sum() == pytest.approx(1.0)
