import dataclasses

import cv2
import numpy as np
import pytest

from tests.synthetic import random_homography, textured_scene, warped_view
from visloc.features import extract_features
from visloc.features.options import FeatureSettings, SiftOptions
from visloc.features.sift import extract_sift, rootsift
from visloc.io.images import ImageOptions, to_gray
from visloc.matching.nn import squared_distances, two_nearest
from visloc.matching.options import MatchOptions


def test_sift_returns_uint8_descriptors_strongest_first():
    gray = to_gray(textured_scene(1))
    features = extract_sift(gray, SiftOptions())
    assert len(features) > 100
    assert features.descriptors.dtype == np.uint8
    assert features.keypoints.dtype == np.float32
    for budget in (50, 333):
        # OpenCV's budget keeps its strongest responses before describing them: the same
        # features, in the same order, as describing everything and keeping the first ones.
        strongest = extract_sift(gray, SiftOptions(n_features=budget))
        assert np.array_equal(strongest.keypoints, features.keypoints[:budget])
        assert np.array_equal(strongest.descriptors, features.descriptors[:budget])


def _one_pass(gray, options, threshold):
    """SIFT at one contrast threshold, as extract_sift returns features."""
    single = dataclasses.replace(options, contrast_threshold=threshold, target_features=0)
    return extract_sift(gray, single)


@pytest.mark.parametrize("target", [15, 40, 100_000])
def test_lower_contrast_thresholds_come_from_one_pass_at_the_floor(target):
    # A faint, blurred scene has too few features at 0.04: the ladder 0.02, 0.01, 0.005 is
    # taken from one pass at 0.005 and must equal a pass of its own at the threshold chosen.
    faint = cv2.GaussianBlur(to_gray(textured_scene(5)), (0, 0), 2.0) // 6 + 100
    options = SiftOptions(target_features=target)
    counts = {t: len(_one_pass(faint, options, t)) for t in (0.04, 0.02, 0.01, 0.005)}
    assert counts[0.04] < counts[0.02] < counts[0.01] < counts[0.005]
    chosen = next((t for t in (0.04, 0.02, 0.01) if counts[t] >= target), 0.005)
    found = extract_sift(faint, options)
    expected = _one_pass(faint, options, chosen)
    assert np.array_equal(found.keypoints, expected.keypoints)
    assert np.array_equal(found.descriptors, expected.descriptors)


def test_flat_image_has_no_features():
    features = extract_sift(np.full((120, 160), 128, np.uint8), SiftOptions())
    assert len(features) == 0
    assert features.descriptors.shape == (0, 128)


def test_ratio_matches_of_a_known_homography_are_geometrically_right():
    scene = textured_scene(7)
    homography = random_homography(3, scene.shape[:2])
    a = extract_sift(to_gray(scene), SiftOptions())
    b = extract_sift(to_gray(warped_view(scene, homography)), SiftOptions())
    d = squared_distances(a.descriptors.astype(np.float32), b.descriptors.astype(np.float32))
    nn = two_nearest(d, axis=1)
    keep = nn.sqdist[:, 0] < 0.49 * nn.sqdist[:, 1]
    assert keep.sum() > 50
    projected = cv2.perspectiveTransform(
        a.keypoints[keep, None, :2].astype(np.float64), homography
    )[:, 0]
    error = np.linalg.norm(projected - b.keypoints[nn.index[keep], :2], axis=1)
    assert np.mean(error < 3.0) > 0.9


def test_rootsift_is_unit_norm_and_hellinger():
    rng = np.random.default_rng(0)
    desc = rng.integers(0, 256, (20, 128)).astype(np.uint8)
    r = rootsift(desc)
    assert np.allclose(np.linalg.norm(r, axis=1), 1.0, atol=1e-5)
    a, b = desc[0].astype(np.float64), desc[1].astype(np.float64)
    bhattacharyya = np.sum(np.sqrt(a / a.sum() * b / b.sum()))
    assert np.sum((r[0] - r[1]) ** 2) == pytest.approx(2 - 2 * bhattacharyya, abs=1e-5)


def test_working_resolution_maps_keypoints_back_to_original_pixels():
    scene = textured_scene(5, (480, 640))
    big = cv2.resize(scene, (1280, 960), interpolation=cv2.INTER_CUBIC)
    at_half = extract_features(big, FeatureSettings(ImageOptions(max_side=640)))
    small_gray = cv2.resize(to_gray(big), (640, 480), interpolation=cv2.INTER_AREA)
    direct = extract_features(small_gray, FeatureSettings(ImageOptions(max_side=0)))
    assert np.allclose(at_half.keypoints[:, :2], direct.keypoints[:, :2] * 2.0, atol=1e-3)
    assert np.array_equal(at_half.descriptors, direct.descriptors)
    assert MatchOptions().ratio_squared == 0.49
