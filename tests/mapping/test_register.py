import dataclasses

import numpy as np

from visloc.mapping.register import RegistrationOptions, loop_closure_pairs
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


def test_scans_without_poses_are_registered(tmp_path):
    """A generated wall seen along a path: the registered poses match the true ones (up to
    the first scan's frame, which registration takes as the world)."""
    from tests.synthetic import look_pose, write_rgbd_frames
    from visloc.engine import LocalExecutor
    from visloc.io.layouts import read_dataset
    from visloc.io.layouts.sevenscenes import SevenScenesOptions
    from visloc.mapping.build import build_map
    from visloc.store import MapStore

    truth = [look_pose((0.08 * k - 0.3, 0.02 * (k % 2), 0.03 * k), 2.0 * k - 6) for k in range(7)]
    root = write_rgbd_frames(tmp_path / "scene", truth)
    dataset = read_dataset("7scenes", root, SevenScenesOptions(ignore_poses=True))
    assert dataset.needs_registration
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        summary = build_map(dataset, store, ex, name="registered")
        map_data = store.load_map()
    assert summary.steps[:2] == ["extract", "register"]
    report = summary.registration
    assert report["scans"] == 7 and report["failed_links"] == []
    assert report["error"]["ate_rmse_m"] < 0.01
    first = np.linalg.inv(truth[0])
    for image, true_pose in zip(map_data.images, truth, strict=True):
        expected = first @ true_pose
        np.testing.assert_allclose(image.pose[:3, 3], expected[:3, 3], atol=0.01)
        # Stored points are world points (in the first scan's frame): taken back to the true
        # world, they lie on the wall z = 2.5 m.
        points = map_data.features[image.id].points3d
        valid = points[np.isfinite(points).all(axis=1)].astype(np.float64)
        true_world = valid @ truth[0][:3, :3].T + truth[0][:3, 3]
        np.testing.assert_allclose(true_world[:, 2], 2.5, atol=0.03)
