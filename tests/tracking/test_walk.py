"""The belief's step along the place graph."""

from __future__ import annotations

import numpy as np

from tests.tracking.test_belief import STILL, point_belief
from visloc.tracking.belief import predict
from visloc.tracking.walk import PlaceWalk


def test_belief_walks_to_the_neighbouring_places_images_evenly():
    # Images (in belief order) of places 0, 2, 0, 3, 1; edges 0 - 1 - 2, which no two
    # consecutive images join, and 0 - 3, which images 2 and 3 do (the belief moves along it).
    walk = PlaceWalk.of(np.array([0, 2, 0, 3, 1]), [(0, 1), (1, 2), (1, 0), (0, 3)], 4)
    at = np.eye(5)
    assert np.allclose(walk.walk(at[[0]]), [[0, 0, 0, 0, 1]])  # place 0's one door: place 1
    assert np.allclose(walk.walk(at[[4]]), [[0.25, 0.5, 0.25, 0, 0]])  # half each way
    assert np.allclose(walk.walk(at[[3]]), [[0, 0, 0, 1, 0]])  # no door to walk: stays
    assert np.allclose(walk.walk(at).sum(axis=1), 1.0)  # mass kept, row by row


def test_a_share_of_the_prediction_walks_to_neighbouring_places():
    # Twenty images, places of five in capture order; places 0 and 3 joined (a door the
    # capture order does not show), and 0 and 1 (which it does: no walk there).
    image_place = np.repeat(np.arange(4), 5)
    walk = PlaceWalk.of(image_place, [(0, 3), (0, 1)], 4)
    belief = point_belief(20, 2, 0.0)
    moved, _ = predict(belief, 0.0, STILL, places=walk)
    still, _ = predict(belief, 0.0, STILL)
    far = moved.sum(axis=0)[15:]
    assert np.allclose(far, far[0]) and far.sum() > 0.005  # spread evenly over place 3
    assert still.sum(axis=0)[15:].sum() < far.sum() / 10
