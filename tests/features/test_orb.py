"""ORB keypoints with TEBLID descriptors, and their unit rows (Hamming distance)."""

import numpy as np
import pytest

from tests.synthetic import textured_scene
from visloc.features import extract_features
from visloc.features.options import FeatureSettings, OrbOptions
from visloc.features.orb import (
    binary_unit_rows,
    extract_orb_teblid,
    fast_thresholds,
    pyramid_levels,
)
from visloc.io.images import ImageOptions, to_gray
from visloc.matching.places import SCALE, matchable_rows


def test_unit_rows_compare_binary_descriptors_by_their_hamming_distance():
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 256, (2, 40, 32), dtype=np.uint8)
    rows_a, rows_b = binary_unit_rows(a), binary_unit_rows(b)
    np.testing.assert_allclose(np.linalg.norm(rows_a, axis=1), 1.0, rtol=1e-6)
    hamming = np.unpackbits(a ^ b, axis=1).sum(axis=1)
    squared = ((rows_a - rows_b) ** 2).sum(axis=1)
    np.testing.assert_array_equal(squared * 256 / 4, hamming)  # exact: ±1/16 per bit
    # Matched as integers: every value is ±SCALE/16, a whole number.
    assert set(np.unique(matchable_rows(a, binary_unit_rows))) == {-SCALE / 16, SCALE / 16}
    assert binary_unit_rows(np.zeros((0, 32), np.uint8)).shape == (0, 256)


def test_the_fast_threshold_is_halved_down_to_its_floor_only_when_asked():
    assert fast_thresholds(OrbOptions()) == [20, 10, 5]
    assert fast_thresholds(OrbOptions(target_features=0)) == [20]
    assert fast_thresholds(OrbOptions(fast_threshold=7, min_fast_threshold=3)) == [7, 3]


def test_orb_teblid_features_are_budgeted_bytes_in_original_pixels():
    scene = textured_scene(3, size=(480, 640))
    few = extract_orb_teblid(to_gray(scene), OrbOptions(n_features=150))
    assert len(few) == 150 and few.descriptors.shape == (150, 32)
    assert few.descriptors.dtype == np.uint8 and few.keypoints.dtype == np.float32
    # Extracted at half size, keypoints come back in the original image's pixels.
    settings = FeatureSettings(ImageOptions(max_side=320), extractor="orb-teblid")
    half = extract_features(scene, settings)
    assert half.keypoints[:, 0].max() > 400 and half.keypoints[:, 1].max() > 300
    flat = extract_orb_teblid(np.full((120, 160), 128, np.uint8), OrbOptions())
    assert flat.descriptors.shape == (0, 32) and flat.keypoints.shape == (0, 4)


def test_a_small_image_is_detected_again_at_lower_fast_thresholds():
    small = to_gray(textured_scene(5, size=(120, 160)))
    once = extract_orb_teblid(small, OrbOptions(target_features=0))
    again = extract_orb_teblid(small, OrbOptions(target_features=10_000))
    assert len(again) > len(once) > 0


@pytest.mark.parametrize("shape", [(1, 2048), (2048, 1), (2, 2), (33, 33), (34, 200)])
def test_degenerate_images_give_few_or_no_features_not_an_opencv_error(shape):
    noise = np.random.default_rng(0).integers(0, 255, shape, dtype=np.uint8)
    features = extract_orb_teblid(noise, OrbOptions())
    assert features.descriptors.shape[1] == 32
    assert pyramid_levels(shape, OrbOptions()) == 0 or len(features) > 0
