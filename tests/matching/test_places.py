import numpy as np
import pytest

import visloc.matching.cells as cells_module
from visloc.features.sift import rootsift
from visloc.matching.cells import SCALE, group_by_cell
from visloc.matching.places import (
    MAX_SQDIST,
    competitors,
    matchable_rows,
    matchable_unit,
    nearest_in_images,
    nearest_in_images_by_cells,
    place_distances,
    place_reach,
    place_votes,
    quantize,
)


def _unit(rows):
    rows = np.asarray(rows, np.float32)
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def _sqdist(query, rows):
    """Squared distances as matched: between the quantized rows, in float64."""
    a, b = quantize(query).astype(np.float64), quantize(rows).astype(np.float64)
    return np.maximum(2.0 - 2.0 * (a @ b.T) / SCALE**2, 0.0)


def test_nearest_in_images_is_exact_per_image():
    rng = np.random.default_rng(0)
    query = _unit(rng.random((7, 16)))
    images = [_unit(rng.random((m, 16))) for m in (5, 0, 9, 3)]
    best = nearest_in_images(query, [quantize(i) for i in images], block=10)  # blocks split
    for j, rows in enumerate(images):
        if len(rows) == 0:
            assert (best[:, j] == MAX_SQDIST).all()
            continue
        np.testing.assert_allclose(best[:, j], _sqdist(query, rows).min(1), atol=1e-6)
        # Quantizing moves a distance by little.
        d = ((query[:, None, :] - rows[None, :, :]) ** 2).sum(-1)
        np.testing.assert_allclose(best[:, j], d.min(1), atol=2e-3)


def test_distances_do_not_depend_on_the_other_images_in_a_block():
    # The products are exact integers: any subset of images, any block size, same bits.
    rng = np.random.default_rng(1)
    query = _unit(rng.random((50, 128)))
    images = [quantize(_unit(rng.random((m, 128)))) for m in (300, 1, 170, 64, 2)]
    whole = nearest_in_images(query, images)
    for chosen, block in (([2], 40_000), ([4, 1], 40_000), ([0, 3, 2], 100)):
        part = nearest_in_images(query[:17], [images[j] for j in chosen], block=block)
        assert np.array_equal(part, whole[:17, chosen])


def test_repeated_structure_votes_for_no_place():
    # Four query features against two places (one image each): feature 0 is unique to place
    # 0, feature 1 to place 1, feature 2 looks alike in both (a repeated door), feature 3
    # matches nothing well.
    best = np.array([[0.05, 0.9], [0.8, 0.1], [0.10, 0.11], [1.5, 1.6]], np.float32)
    image_place = np.array([0, 1])
    competes = competitors(np.array([0, 1]), place_reach(2, [], 0)[0])
    votes = place_votes(best, image_place, competes, ratio_squared=0.64)
    assert votes.voter_place.tolist() == [0, 1, -1, -1]
    np.testing.assert_allclose(votes.votes, [np.log(0.9 / 0.05), np.log(0.8 / 0.1)], rtol=1e-5)


def test_neighbouring_places_do_not_compete():
    chain = [(0, 1), (1, 2), (2, 3)]
    near, covered = place_reach(4, chain, hops=1)
    assert covered == 1
    assert near.toarray().tolist() == [[1, 1, 0, 0], [1, 1, 1, 0], [0, 1, 1, 1], [0, 0, 1, 1]]
    assert place_reach(4, chain, hops=2)[0][0].toarray().tolist() == [[1, 1, 1, 0]]
    competes = competitors(np.array([0, 1, 3]), near)
    assert competes.tolist() == [[False, False, True], [False, False, True], [True, True, False]]
    # A feature seen alike in places 0 and 1 (neighbours) still votes, against place 3.
    best = np.array([[0.05, 0.06, 0.9]], np.float32)
    votes = place_votes(best, np.array([0, 1, 2]), competes, ratio_squared=0.64)
    assert votes.voter_place.tolist() == [0]


def test_place_distances_are_exact_hops_and_stop_at_the_cap():
    # A chain 0-1-2-3 with a branch 1-4.
    edges = [(0, 1), (1, 2), (2, 3), (1, 4)]
    levels = place_distances(5, edges, 3)
    as_sets = [set(zip(lo.tolist(), hi.tolist(), strict=True)) for lo, hi in levels]
    assert as_sets == [
        {(0, 1), (1, 2), (2, 3), (1, 4)},
        {(0, 2), (0, 4), (1, 3), (2, 4)},
        {(0, 3), (3, 4)},
    ]
    assert place_distances(5, edges, 10)[3:] == []  # nothing is further than 3 hops
    # Reach after one step: 5 places with themselves and 4 edges both ways = 13 entries.
    assert len(place_distances(5, edges, 3, max_pairs=13)) == 1
    assert place_distances(5, edges, 3, max_pairs=12) == []
    assert place_distances(3, [], 2) == []


@pytest.mark.parametrize("seed", range(4))
def test_place_reach_is_the_graph_distance(seed):
    from scipy import sparse
    from scipy.sparse.csgraph import shortest_path

    rng = np.random.default_rng(seed)
    n = 60
    # A chain with random shortcuts and an isolated tail: several components and cycles.
    edges = [(i, i + 1) for i in range(45)] + [
        tuple(sorted(p)) for p in rng.integers(0, 50, (8, 2)).tolist() if p[0] != p[1]
    ]
    a, b = np.array(edges).T
    graph = sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    distance = shortest_path(graph, directed=False, unweighted=True)
    for hops in (0, 1, 2, 3, 7, 30):
        reach, covered = place_reach(n, edges, hops)
        assert covered == hops
        np.testing.assert_array_equal(reach.toarray() > 0, distance <= hops)
        places = rng.choice(n, 12, replace=False)
        np.testing.assert_array_equal(
            competitors(places, reach), distance[np.ix_(places, places)] > hops
        )


def test_place_reach_stops_short_of_its_cap():
    edges = [(0, 1), (1, 2), (2, 3), (1, 4)]
    # 13 entries within one hop (5 places with themselves, 4 edges both ways), 21 within two.
    reach, covered = place_reach(5, edges, 3, max_pairs=18)
    assert covered == 1 and reach.nnz == 13
    assert place_reach(5, edges, 3, max_pairs=12)[1] == 0
    assert place_reach(5, edges, 3, max_pairs=25)[1] == 3


def test_cell_restricted_search_agrees_where_the_cells_hold_the_neighbours():
    rng = np.random.default_rng(3)
    query = _unit(rng.random((20, 8)))
    images = [_unit(rng.random((m, 8))) for m in (6, 9, 4)]
    exact = nearest_in_images(query, [quantize(i) for i in images])

    def grouped(cells_of, n_cells):
        return [group_by_cell(quantize(i), cells_of(i), n_cells) for i in images]

    # Every row in one cell: the search is exact.
    one_cell = grouped(lambda i: np.zeros(len(i), np.int64), 1)
    same = nearest_in_images_by_cells(query, np.zeros((20, 1), np.int64), one_cell)
    np.testing.assert_allclose(same, exact, atol=1e-5)
    # Map rows split over cells 0 and 1: a query row searching only cell 1 sees only those.
    split = grouped(lambda i: np.arange(len(i)) % 2, 2)
    only_odd = nearest_in_images_by_cells(query, np.ones((20, 1), np.int64), split)
    for j, rows in enumerate(images):
        np.testing.assert_allclose(only_odd[:, j], _sqdist(query, rows[1::2]).min(1), atol=1e-6)
    both = nearest_in_images_by_cells(query, np.array([[0, 1]] * 20), split)
    np.testing.assert_allclose(both, exact, atol=1e-5)
    none = nearest_in_images_by_cells(query, np.full((20, 1), 7), split)
    assert (none == MAX_SQDIST).all()


def test_cell_search_per_query_row_sees_only_its_cells():
    # Query rows search different cells; an image may lack a cell altogether.
    rng = np.random.default_rng(5)
    query = _unit(rng.random((30, 8)))
    images = [_unit(rng.random((m, 8))) for m in (12, 0, 7, 15)]
    cells = [rng.integers(0, 5, len(i)) for i in images]
    cells[2][:] = 3  # image 2 only in cell 3
    query_cells = np.stack([rng.choice(5, 2, replace=False) for _ in range(30)])
    found = nearest_in_images_by_cells(
        query,
        query_cells,
        [group_by_cell(quantize(i), c, 5) for i, c in zip(images, cells, strict=True)],
    )
    for j, (rows, row_cells) in enumerate(zip(images, cells, strict=True)):
        for r in range(30):
            seen = rows[np.isin(row_cells, query_cells[r])]
            want = _sqdist(query[r : r + 1], seen).min() if len(seen) else MAX_SQDIST
            assert abs(found[r, j] - want) < 1e-6


def test_cell_search_equals_the_exact_search_of_each_rows_cells(monkeypatch):
    # Skewed cells (one image has 60 rows in cell 2: many levels), empty images first, last
    # and between, and query cells the map does not have (6, 9): every distance bit-identical
    # to the plain search of the rows in the query row's cells.
    rng = np.random.default_rng(11)
    n_cells, query = 6, _unit(rng.random((50, 16)))
    images = [_unit(rng.random((m, 16))) for m in (0, 9, 60, 0, 3, 25, 1, 0)]
    cells = [rng.integers(0, n_cells, len(i)) for i in images]
    cells[2][:] = 2
    cells[5][:20] = 4
    query_cells = np.stack([rng.choice(n_cells + 4, 3, replace=False) for _ in range(50)])
    # Query rows whose nearest row is the long image's last (its cell's deepest level).
    query[:4] = images[2][-1]
    query_cells[:4, 0] = 2
    grouped = [group_by_cell(quantize(i), c, n_cells) for i, c in zip(images, cells, strict=True)]
    found = nearest_in_images_by_cells(query, query_cells, grouped)
    per_cell = np.stack(
        [
            nearest_in_images(
                query, [quantize(i)[c == cell] for i, c in zip(images, cells, strict=True)]
            )
            for cell in range(n_cells + 4)
        ]
    )  # (cells, N, K)
    want = per_cell[query_cells.T, np.arange(50)].min(axis=0)
    assert np.array_equal(found, want)
    assert (found[:4, 2] < 1e-3).all()
    assert (found[:, [0, 3, 7]] == MAX_SQDIST).all()
    # A table budget of 7 query rows a block: the same distances, block by block.
    monkeypatch.setattr(cells_module, "CELL_TABLE_BYTES", 7 * 8 * 3 * len(images))
    assert np.array_equal(nearest_in_images_by_cells(query, query_cells, grouped), want)


def test_grouping_by_cell_keeps_the_feature_order_recoverable():
    rows = _unit(np.arange(1, 13, dtype=np.float32).reshape(6, 2))
    grouped = group_by_cell(quantize(rows), np.array([2, 0, 2, 1, 0, 2]), 4)
    assert grouped.bounds.tolist() == [0, 2, 3, 6, 6]
    assert grouped.order.tolist() == [1, 4, 3, 0, 2, 5]  # stable within a cell
    assert grouped.rows.dtype == np.int16  # half the memory of float32, the same integers
    assert np.array_equal(grouped.rows, quantize(rows[grouped.order]))
    np.testing.assert_allclose(grouped.in_feature_order(), rows, atol=0.5 / SCALE)


def test_raw_sift_becomes_the_quantized_rootsift_in_one_pass():
    raw = np.random.default_rng(4).integers(0, 200, (40, 128)).astype(np.float32)
    rows = matchable_rows(raw, rootsift)
    assert np.array_equal(rows, np.rint(rows))  # integers
    assert np.abs(rows - quantize(rootsift(raw))).max() <= 1.0  # the same up to rounding
    np.testing.assert_allclose(np.linalg.norm(rows, axis=1), SCALE, rtol=1e-3)


def test_matchable_unit_rows_are_the_grouped_rows_given_back_in_feature_order():
    sift = np.random.default_rng(3).integers(0, 256, (50, 128)).astype(np.uint8)
    grouped = group_by_cell(matchable_rows(sift, rootsift), np.arange(50) % 7, 7)
    np.testing.assert_array_equal(matchable_unit(sift, rootsift), grouped.in_feature_order())
