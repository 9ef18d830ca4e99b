import numpy as np

from tests.synthetic import random_homography, textured_scene, warped_view
from visloc.features import extract_features
from visloc.features.options import FeatureSettings
from visloc.features.sift import rootsift
from visloc.matching.places import matchable_unit
from visloc.matching.verify import geometric_inliers, verified_inliers


def test_matches_that_agree_with_a_homography_survive():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 300, (60, 2))
    H = np.array([[1.05, 0.02, 8.0], [-0.03, 0.98, -5.0], [1e-5, 2e-5, 1.0]])
    mapped = np.c_[points, np.ones(60)] @ H.T
    mapped = mapped[:, :2] / mapped[:, 2:]
    mapped[:15] = rng.uniform(0, 300, (15, 2))  # 15 wrong matches
    for model in ("homography", "fundamental"):
        mask = geometric_inliers(points, mapped, model, threshold_px=2.0)
        assert mask[15:].mean() > 0.95
        if model == "homography":
            assert not mask[:15].any()
    assert not geometric_inliers(points[:5], mapped[:5], "fundamental").any()  # too few
    assert geometric_inliers(points[:5], mapped[:5], "none").all()


def test_verified_inliers_count_mutual_matches_that_agree_with_one_model():
    scene = textured_scene(11)
    view = warped_view(scene, random_homography(3, scene.shape[:2]))
    a, b = (extract_features(rgb, FeatureSettings()) for rgb in (scene, view))
    same = verified_inliers(
        a.keypoints,
        matchable_unit(a.descriptors, rootsift),
        b.keypoints,
        matchable_unit(b.descriptors, rootsift),
    )
    assert same >= 50
    # Another scene: hardly a mutual match, and none that agree with one model.
    other = extract_features(textured_scene(12), FeatureSettings())
    scattered = verified_inliers(
        a.keypoints,
        matchable_unit(a.descriptors, rootsift),
        other.keypoints,
        matchable_unit(other.descriptors, rootsift),
    )
    assert scattered < 12
    one = verified_inliers(
        a.keypoints[:1],
        matchable_unit(a.descriptors[:1], rootsift),
        b.keypoints,
        matchable_unit(b.descriptors, rootsift),
    )
    assert one == 0
