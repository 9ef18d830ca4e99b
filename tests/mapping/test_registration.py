import dataclasses

import numpy as np

from visloc.mapping.registration import RegistrationOptions, loop_closure_pairs
from visloc.types import Features


def _scan(descriptors: np.ndarray) -> Features:
    keypoints = np.zeros((len(descriptors), 4), np.float32)
    return Features(keypoints, descriptors, points3d=np.zeros((len(descriptors), 3), np.float32))


def test_loop_closures_are_shortlisted_by_visual_words():
    rng = np.random.default_rng(0)
    places = [rng.integers(0, 256, (80, 128)).astype(np.uint8) for _ in range(5)]
    # Scans 0-4 see five different places; scan 5 returns to place 1, scan 6 to place 3.
    scans = [_scan(d) for d in places] + [_scan(places[1]), _scan(places[3])]
    options = dataclasses.replace(
        RegistrationOptions(), loop_all_pairs_up_to=0, loop_candidates=1, vocabulary_words=64
    )
    pairs = loop_closure_pairs(scans, options)
    assert (1, 5) in pairs and (3, 6) in pairs
    assert all(j - i >= options.loop_gap for i, j in pairs)
    assert len(pairs) == len(scans) - options.loop_gap  # one candidate per scan
    every = loop_closure_pairs(scans, RegistrationOptions())  # few pairs: all of them
    assert len(every) == sum(max(0, j - options.loop_gap + 1) for j in range(len(scans)))
