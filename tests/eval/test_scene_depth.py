import numpy as np

from visloc.eval.scene_depth import stratified_by_angle


def test_far_queries_are_kept_when_queries_are_thinned():
    # 30 near queries (0-5°), 3 at 12°, 1 at 25°, 2 with no overlapping scan (NaN).
    angles = np.array([1.0] * 30 + [12.0] * 3 + [25.0] + [np.nan] * 2)
    chosen = stratified_by_angle(angles, 8)
    assert len(chosen) == 8
    assert set(chosen[angles[chosen] > 5]) == {30, 31, 32, 33}  # every far query
    near = chosen[angles[chosen] < 5]
    assert len(near) == 4 and near[0] == 0 and near[-1] == 29  # spread over the sequence
    assert list(stratified_by_angle(angles, 100)) == list(range(34))  # NaN never chosen
