import cv2
import numpy as np
import pytest

from tests.synthetic import random_homography, textured_scene, warped_view
from visloc.config import ImageOptions, MatchOptions, SiftOptions
from visloc.features import extract_features
from visloc.features.sift import extract_sift, rootsift
from visloc.io.images import to_gray
from visloc.matching.nn import squared_distances, two_nearest


def test_sift_returns_uint8_descriptors_strongest_first():
    gray = to_gray(textured_scene(1))
    features = extract_sift(gray, SiftOptions())
    assert len(features) > 100
    assert features.descriptors.dtype == np.uint8
    assert features.keypoints.dtype == np.float32
    strongest = extract_sift(gray, SiftOptions(n_features=50))
    # OpenCV's own top-50 by response are the first 50 of the full, response-sorted list.
    assert np.allclose(features.keypoints[:50, :2], strongest.keypoints[:50, :2], atol=1e-3)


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
    at_half = extract_features(big, ImageOptions(max_side=640), SiftOptions())
    small_gray = cv2.resize(to_gray(big), (640, 480), interpolation=cv2.INTER_AREA)
    direct = extract_features(small_gray, ImageOptions(max_side=0), SiftOptions())
    assert np.allclose(at_half.keypoints[:, :2], direct.keypoints[:, :2] * 2.0, atol=1e-3)
    assert np.array_equal(at_half.descriptors, direct.descriptors)
    assert MatchOptions().ratio_squared == 0.49
