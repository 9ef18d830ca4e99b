import dataclasses

import cv2
import numpy as np
import pytest

from visloc.engine import LocalExecutor
from visloc.features.asift import MIN_VIEW_SIDE, affine_views, extract_asift, views_for_size
from visloc.features.options import AsiftOptions, SiftOptions
from visloc.features.sift import features_from_table, keypoint_table
from visloc.io.images import to_gray

from ..synthetic import textured_scene


def test_views_follow_opencv_sampling():
    views = affine_views(AsiftOptions())
    tilts = np.array([t for t, _ in views])
    # t = 1 once, then √2^k for k = 1..5 with 180 / (72 / t) rotations (rounded down) each.
    assert views[0] == (1.0, 0.0)
    assert [int((np.isclose(tilts, 2 ** (k / 2))).sum()) for k in range(1, 6)] == [4, 5, 8, 10, 15]
    assert len(views) == 43  # what cv2.AffineFeature simulates by default
    rolls = [r for t, r in views if np.isclose(t, 2.0)]
    assert rolls == pytest.approx([0.0, 36.0, 72.0, 108.0, 144.0])
    assert affine_views(AsiftOptions(max_tilt=0)) == [(1.0, 0.0)]
    assert len(affine_views(AsiftOptions(min_tilt=1))) == len(views) - 1


@pytest.mark.parametrize("views_per_task", [1, 7])
def test_views_as_tasks_give_the_features_of_one_call(views_per_task):
    gray = to_gray(textured_scene(3))
    sift, options = SiftOptions(), AsiftOptions(max_tilt=3)
    whole = extract_asift(gray, sift, options)
    # OpenCV's own view list (its constructor) gives the same features as ours.
    keypoints, descriptors = cv2.AffineFeature_create(cv2.SIFT_create(), 3).detectAndCompute(
        gray, None
    )
    opencv = features_from_table(keypoint_table(keypoints), descriptors)
    np.testing.assert_array_equal(opencv.keypoints, whole.keypoints)
    with LocalExecutor(2) as executor:
        split = extract_asift(
            gray, sift, dataclasses.replace(options, views_per_task=views_per_task), executor
        )
    assert len(whole) > 500
    np.testing.assert_array_equal(split.keypoints, whole.keypoints)
    np.testing.assert_array_equal(split.descriptors, whole.descriptors)


def test_asift_finds_more_than_sift_and_keeps_the_image_frame():
    gray = to_gray(textured_scene(5))
    plain = extract_asift(gray, SiftOptions(), AsiftOptions(max_tilt=0))
    affine = extract_asift(gray, SiftOptions(), AsiftOptions(max_tilt=3))
    assert len(affine) > 3 * len(plain)
    height, width = gray.shape
    assert (affine.keypoints[:, 0] >= -1).all() and (affine.keypoints[:, 0] <= width).all()
    assert (affine.keypoints[:, 1] >= -1).all() and (affine.keypoints[:, 1] <= height).all()


def test_asift_feature_budget_per_view_and_in_all():
    gray = to_gray(textured_scene(5, (480, 640)))
    sift = SiftOptions()
    free = extract_asift(
        gray, sift, AsiftOptions(max_tilt=2, max_features_per_view=0, max_features=0)
    )
    views = len(affine_views(AsiftOptions(max_tilt=2)))
    per_view = extract_asift(
        gray, sift, AsiftOptions(max_tilt=2, max_features_per_view=50, max_features=0)
    )
    # OpenCV's per-view cap keeps ties and extra orientations of the last kept point.
    assert len(free) > 2 * views * 50 and views * 40 < len(per_view) <= views * 55
    capped = extract_asift(
        gray, sift, AsiftOptions(max_tilt=2, max_features_per_view=0, max_features=300)
    )
    # The 300 strongest of the uncapped detection.
    np.testing.assert_array_equal(capped.keypoints, free.subset(300).keypoints)
    np.testing.assert_array_equal(capped.descriptors, free.subset(300).descriptors)


def test_views_that_would_squeeze_the_image_to_nothing_are_skipped():
    views = affine_views(AsiftOptions())
    assert views_for_size(views, (480, 640)) == views  # every view of an ordinary photo
    kept = views_for_size(views, (40, 4000))
    assert kept and all(MIN_VIEW_SIDE * tilt <= 40 for tilt, _ in kept) and len(kept) < len(views)
    assert views_for_size(views, (4000, 1)) == []
    for shape in ((1, 1), (4000, 1), (1, 4000)):
        features = extract_asift(np.full(shape, 128, np.uint8), SiftOptions(), AsiftOptions())
        assert len(features) == 0 and features.descriptors.shape == (0, 128)
