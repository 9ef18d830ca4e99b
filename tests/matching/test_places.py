import numpy as np

from visloc.matching.places import (
    MAX_SQDIST,
    competitors,
    nearest_in_images,
    neighbourhoods,
    place_votes,
)


def _unit(rows):
    rows = np.asarray(rows, np.float32)
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def test_nearest_in_images_is_exact_per_image():
    rng = np.random.default_rng(0)
    query = _unit(rng.random((7, 16)))
    images = [_unit(rng.random((m, 16))) for m in (5, 0, 9, 3)]
    best = nearest_in_images(query, images, block=10)  # blocks split the images
    for j, rows in enumerate(images):
        if len(rows) == 0:
            assert (best[:, j] == MAX_SQDIST).all()
            continue
        d = ((query[:, None, :] - rows[None, :, :]) ** 2).sum(-1)
        np.testing.assert_allclose(best[:, j], d.min(1), atol=1e-5)


def test_repeated_structure_votes_for_no_place():
    # Four query features against two places (one image each): feature 0 is unique to place
    # 0, feature 1 to place 1, feature 2 looks alike in both (a repeated door), feature 3
    # matches nothing well.
    best = np.array([[0.05, 0.9], [0.8, 0.1], [0.10, 0.11], [1.5, 1.6]], np.float32)
    image_place = np.array([0, 1])
    competes = competitors(np.array([0, 1]), neighbourhoods(2, [], 0))
    votes = place_votes(best, image_place, competes, ratio_squared=0.64)
    assert votes.voter_place.tolist() == [0, 1, -1, -1]
    np.testing.assert_allclose(votes.votes, [np.log(0.9 / 0.05), np.log(0.8 / 0.1)], rtol=1e-5)


def test_neighbouring_places_do_not_compete():
    near = neighbourhoods(4, [(0, 1), (1, 2), (2, 3)], hops=1)
    assert near[1] == {0, 1, 2} and near[3] == {2, 3}
    assert neighbourhoods(4, [(0, 1), (1, 2), (2, 3)], hops=2)[0] == {0, 1, 2}
    competes = competitors(np.array([0, 1, 3]), near)
    assert competes.tolist() == [[False, False, True], [False, False, True], [True, True, False]]
    # A feature seen alike in places 0 and 1 (neighbours) still votes, against place 3.
    best = np.array([[0.05, 0.06, 0.9]], np.float32)
    votes = place_votes(best, np.array([0, 1, 2]), competes, ratio_squared=0.64)
    assert votes.voter_place.tolist() == [0]


def test_cell_restricted_search_agrees_where_the_cells_hold_the_neighbours():
    from visloc.matching.places import nearest_in_images_by_cells

    rng = np.random.default_rng(3)
    query = _unit(rng.random((20, 8)))
    images = [_unit(rng.random((m, 8))) for m in (6, 9, 4)]
    exact = nearest_in_images(query, images)
    # Every row in one cell: the search is exact.
    one_cell = [np.zeros(len(i), np.int64) for i in images]
    same = nearest_in_images_by_cells(query, np.zeros((20, 1), np.int64), images, one_cell)
    np.testing.assert_allclose(same, exact, atol=1e-5)
    # Map rows split over cells 0 and 1: a query row searching only cell 1 sees only those.
    split = [np.arange(len(i)) % 2 for i in images]
    only_odd = nearest_in_images_by_cells(query, np.ones((20, 1), np.int64), images, split)
    for j, rows in enumerate(images):
        d = ((query[:, None, :] - rows[None, 1::2, :]) ** 2).sum(-1)
        np.testing.assert_allclose(only_odd[:, j], d.min(1), atol=1e-5)
    both = nearest_in_images_by_cells(query, np.array([[0, 1]] * 20), images, split)
    np.testing.assert_allclose(both, exact, atol=1e-5)
    none = nearest_in_images_by_cells(query, np.full((20, 1), 7), images, split)
    assert (none == MAX_SQDIST).all()
