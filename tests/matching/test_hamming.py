"""Hamming matching on packed bits, exactly: against a NumPy popcount reference, against the
float path on the same descriptors' unit rows, and the same in any block."""

from __future__ import annotations

import numpy as np
import pytest

import visloc.matching.cells as cells_module
from visloc.features.bits import hamming_distances
from visloc.features.orb import binary_unit_rows
from visloc.matching import hamming
from visloc.matching.cells import group_by_cell
from visloc.matching.nn import mutual_matches as float_mutual_matches
from visloc.matching.options import MatchOptions
from visloc.matching.places import (
    MAX_SQDIST,
    matchable_rows,
    nearest_in_images,
    nearest_in_images_by_cells,
)


def _bits(rng: np.random.Generator, n: int, n_bytes: int = 32) -> np.ndarray:
    return rng.integers(0, 256, (n, n_bytes), dtype=np.uint8)


def _popcount_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.unpackbits(a[:, None, :] ^ b[None, :, :], axis=2).sum(axis=2)


@pytest.mark.parametrize("n_bytes", [32, 8, 5])
def test_hamming_distances_are_the_popcount_of_the_xor(n_bytes):
    rng = np.random.default_rng(1)
    a, b = _bits(rng, 37, n_bytes), _bits(rng, 53, n_bytes)
    assert np.array_equal(hamming_distances(a, b), _popcount_reference(a, b))
    assert hamming_distances(a[:0], b).shape == (0, 53)
    with pytest.raises(ValueError, match="bytes"):
        hamming_distances(a, _bits(rng, 3, n_bytes + 1))


def test_unit_scale_is_the_unit_rows_squared_distance():
    rng = np.random.default_rng(2)
    a, b = _bits(rng, 20), _bits(rng, 30)
    unit_a, unit_b = binary_unit_rows(a), binary_unit_rows(b)
    exact = ((unit_a[:, None, :] - unit_b[None, :, :]) ** 2).sum(axis=2)
    scaled = hamming.unit_sqdist(hamming_distances(a, b), 32)
    assert np.allclose(scaled, exact, atol=1e-6)
    assert hamming.unit_sqdist(np.array([128]), 32)[0] == MAX_SQDIST  # half the bits: chance


def _images(rng: np.random.Generator, sizes: list[int]) -> list[np.ndarray]:
    return [_bits(rng, size) for size in sizes]


def test_nearest_in_images_matches_the_float_path_and_any_block():
    rng = np.random.default_rng(3)
    query = _bits(rng, 40)
    images = _images(rng, [12, 0, 30, 7, 25])
    packed = hamming.nearest_in_images(query, images)
    reference = np.stack(
        [
            np.minimum(_popcount_reference(query, i).min(axis=1) * (4 / 256), MAX_SQDIST)
            if len(i)
            else np.full(40, MAX_SQDIST)
            for i in images
        ],
        axis=1,
    )
    assert np.array_equal(packed, reference.astype(np.float32))
    for block in (1, 20, 10_000):
        assert np.array_equal(hamming.nearest_in_images(query, images, block=block), packed)
    # The float path on the same descriptors' unit rows gives the same distances (rounded).
    float_rows = [matchable_rows(i, binary_unit_rows) for i in images]
    floats = nearest_in_images(binary_unit_rows(query), float_rows)
    assert np.allclose(floats, packed, atol=2e-3)


def test_nearest_by_cells_compares_only_within_the_query_rows_cells():
    rng = np.random.default_rng(4)
    n_cells = 6
    query = _bits(rng, 25)
    query_cells = rng.integers(0, n_cells, (25, 2))
    images, cells = _images(rng, [15, 22, 0, 9]), []
    grouped = []
    for image in images:
        image_cells = rng.integers(0, n_cells, len(image))
        cells.append(image_cells)
        grouped.append(group_by_cell(image, image_cells, n_cells))
    found = hamming.nearest_in_images_by_cells(query, query_cells, grouped)
    # A table budget of 3 query rows a block: the same distances, block by block.
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(cells_module, "CELL_TABLE_BYTES", 3 * 8 * 2 * len(grouped))
        assert np.array_equal(
            hamming.nearest_in_images_by_cells(query, query_cells, grouped), found
        )
    for row in range(len(query)):
        for k, (image, image_cells) in enumerate(zip(images, cells, strict=True)):
            inside = np.isin(image_cells, query_cells[row])
            # Past chance level (more than half the bits differ) is chance level.
            expected = (
                min(_popcount_reference(query[row : row + 1], image[inside]).min() / 64, 2.0)
                if inside.any()
                else MAX_SQDIST
            )
            assert found[row, k] == np.float32(expected), (row, k)
    # The packed rows survive grouping and come back in feature order.
    assert grouped[0].rows.dtype == np.uint8
    assert np.array_equal(grouped[0].in_feature_order(), images[0])
    # Against the float path's cells on the unit rows: the same distances.
    float_grouped = [
        group_by_cell(matchable_rows(i, binary_unit_rows), c, n_cells)
        for i, c in zip(images, cells, strict=True)
    ]
    floats = nearest_in_images_by_cells(binary_unit_rows(query), query_cells, float_grouped)
    assert np.allclose(floats, found, atol=2e-3)


def test_mutual_matches_are_the_float_paths_on_unit_rows():
    rng = np.random.default_rng(5)
    b = _bits(rng, 60)
    # a: noisy copies of 30 of b's rows (a few bits flipped), then 20 unrelated rows.
    flips = np.unpackbits(b[:30], axis=1)
    flips[rng.random(flips.shape) < 0.05] ^= 1
    a = np.concatenate([np.packbits(flips, axis=1), _bits(rng, 20)])
    rows, columns = hamming.mutual_matches(a, b, 0.64)
    assert len(rows) >= 25 and np.array_equal(columns, rows)  # the copies find their rows
    float_rows, float_columns = float_mutual_matches(
        binary_unit_rows(a), binary_unit_rows(b), MatchOptions(ratio_squared=0.64, matcher="brute")
    )
    assert np.array_equal(rows, float_rows) and np.array_equal(columns, float_columns)
    assert len(hamming.mutual_matches(a[:1], b, 0.64)[0]) == 0
