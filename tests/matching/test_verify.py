import numpy as np

from visloc.matching.verify import geometric_inliers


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
