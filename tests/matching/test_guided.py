"""Guided matching exactly, on generated points and descriptors: the window's pairs against
every pair's distance, each point's nearest in its window with the ratio test, one point a
query feature, and both kinds of descriptor on the unit rows' scale."""

from __future__ import annotations

import numpy as np
import pytest

import visloc.matching.guided as guided
from visloc.features.orb import binary_unit_rows
from visloc.matching.guided import GUIDED_MAX_SQDIST, guided_matches, pair_sqdist, window_pairs


def _all_pairs_within(projected: np.ndarray, keypoints: np.ndarray, radius: float) -> set:
    gap = projected[:, None, :] - keypoints[None, :, :]
    within = (gap**2).sum(axis=2) <= radius * radius  # NaN rows compare False
    return set(zip(*(v.tolist() for v in np.nonzero(within)), strict=True))


@pytest.mark.parametrize("seed", range(6))
def test_window_pairs_are_every_pair_within_the_radius(seed):
    rng = np.random.default_rng(seed)
    keypoints = rng.uniform(0, 640, (int(rng.integers(1, 400)), 2))
    projected = rng.uniform(-80, 720, (int(rng.integers(1, 500)), 2))
    projected[::7] = np.nan  # behind the camera
    radius = float(rng.uniform(2, 60))
    points, columns = window_pairs(projected, keypoints, radius)
    assert set(zip(points.tolist(), columns.tolist(), strict=True)) == _all_pairs_within(
        projected, keypoints, radius
    )
    assert len(set(zip(points.tolist(), columns.tolist(), strict=True))) == len(points)
    assert np.all(np.diff(points) >= 0)  # grouped by point


def test_a_window_search_crowded_past_its_bound_pairs_nothing(monkeypatch):
    keypoints = np.full((40, 2), 100.0)
    projected = np.full((30, 2), 101.0)  # every point over every keypoint: 1,200 pairs
    assert len(window_pairs(projected, keypoints, 5.0)[0]) == 1200
    monkeypatch.setattr(guided, "MAX_WINDOW_CANDIDATES", 1199)
    assert len(window_pairs(projected, keypoints, 5.0)[0]) == 0


def test_window_pairs_of_nothing():
    keypoints = np.array([[10.0, 10.0]])
    assert len(window_pairs(np.full((3, 2), np.nan), keypoints, 5.0)[0]) == 0
    assert len(window_pairs(np.array([[500.0, 500.0]]), keypoints, 5.0)[0]) == 0
    assert len(window_pairs(np.array([[10.0, 10.0]]), keypoints[:0], 5.0)[0]) == 0


def test_pair_distances_on_the_unit_rows_scale_for_bits_and_floats():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (30, 32), dtype=np.uint8)
    points, columns = rng.integers(0, 20, 50), rng.integers(0, 30, 50)
    bits = np.unpackbits(a[points] ^ b[columns], axis=1).sum(axis=1)
    expected = np.multiply(bits, np.float32(4.0 / 256), dtype=np.float32)
    assert np.array_equal(pair_sqdist(a, b, points, columns), expected)
    # The same descriptors as unit rows give the same distances (to float rounding).
    unit_a, unit_b = binary_unit_rows(a), binary_unit_rows(b)
    floats = pair_sqdist(unit_a, unit_b, points, columns)
    assert np.allclose(floats, 4.0 * bits / 256, atol=1e-5)
    # Rows that are not a whole number of 64-bit words.
    odd_a, odd_b = a[:, :5].copy(), b[:, :5].copy()
    odd = np.unpackbits(odd_a[points] ^ odd_b[columns], axis=1).sum(axis=1)
    expected = np.multiply(odd, np.float32(4.0 / 40), dtype=np.float32)
    assert np.array_equal(pair_sqdist(odd_a, odd_b, points, columns), expected)


def test_each_point_takes_its_nearest_in_the_window_by_the_ratio_test():
    # Map point 0 near query 0 and 1: query 1 is the same descriptor, query 0 far in bits.
    # Point 1 has two equally good candidates (fails the ratio test); point 2 one within
    # its window; point 3 has a candidate past the ceiling; point 4 sees nothing.
    rng = np.random.default_rng(0)
    query = rng.integers(0, 256, (6, 32), dtype=np.uint8)
    keypoints = np.array(
        [[100, 100], [104, 100], [300, 300], [302, 300], [500, 100], [50, 400]], float
    )
    map_rows = np.empty((5, 32), np.uint8)
    map_rows[0] = query[1]
    map_rows[1] = query[2]
    query[3] = query[2]
    map_rows[2] = query[4]
    map_rows[3] = ~query[5]  # every bit differs
    map_rows[4] = query[0]
    projected = np.array([[101, 100], [301, 300], [501, 101], [51, 401], [900, 900]], float)
    points, rows = guided_matches(
        projected, map_rows, keypoints, query, radius_px=8.0, ratio_squared=0.64
    )
    assert dict(zip(rows.tolist(), points.tolist(), strict=True)) == {1: 0, 4: 2}


def test_a_query_feature_claimed_twice_goes_to_the_nearest_point():
    rng = np.random.default_rng(5)
    query = rng.integers(0, 256, (1, 32), dtype=np.uint8)
    near_copy, far_copy = query[0].copy(), query[0].copy()
    far_copy[:2] ^= 0xFF  # 16 bits differ
    map_rows = np.stack([far_copy, near_copy])
    keypoints = np.array([[10.0, 10.0]])
    projected = np.array([[11.0, 10.0], [12.0, 10.0]])
    points, rows = guided_matches(
        projected, map_rows, keypoints, query, radius_px=5.0, ratio_squared=0.64
    )
    assert points.tolist() == [1] and rows.tolist() == [0]
    assert pytest.approx(4 * 100 / 256) == GUIDED_MAX_SQDIST
