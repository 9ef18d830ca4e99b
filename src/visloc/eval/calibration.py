"""The colour camera's focal length, estimated from posed 7-Scenes frames (visloc eval focal)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import DatasetError
from visloc.features import extract_features
from visloc.features.options import FeatureSettings, SiftOptions
from visloc.features.sift import rootsift
from visloc.geometry.calibration import (
    PairObservations,
    estimate_focal,
    intrinsics_with_focal,
    reprojection_errors,
)
from visloc.io.images import load_depth, load_image
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.io.layouts.sevenscenes import records as seven_scenes_records
from visloc.matching.nn import mutual_matches
from visloc.matching.options import MatchOptions

#: A frame pair with fewer mutual matches says too little about the focal length.
MIN_PAIR_MATCHES = 20


def frame_pairs(
    root: Path, stride: int, gap: int, until: int | None = None
) -> tuple[list[PairObservations], np.ndarray]:
    """Observations of frame pairs ``gap`` frames apart (every ``stride``-th frame, both
    before frame ``until`` when given), and K."""
    records = seven_scenes_records(root, SevenScenesOptions(until=until))
    options = MatchOptions(ratio_squared=0.64)
    # Every feature at OpenCV's contrast threshold: the study's own extraction, which the
    # map's feature budget does not change.
    settings = FeatureSettings(sift=SiftOptions(n_features=0, target_features=0))
    pairs = []
    for a, b in zip(records[::stride], records[gap::stride], strict=False):
        if a.depth_path is None or a.pose is None or b.pose is None:
            continue
        fa = extract_features(load_image(a.path), settings)
        fb = extract_features(load_image(b.path), settings)
        qa, qb = mutual_matches(rootsift(fa.descriptors), rootsift(fb.descriptors), options)
        if len(qa) < MIN_PAIR_MATCHES:
            continue
        pairs.append(
            PairObservations(
                fa.keypoints[qa, :2].astype(np.float64),
                None,
                fb.keypoints[qb, :2].astype(np.float64),
                a.pose,
                b.pose,
                depth_image_a=load_depth(a.depth_path),
                depth_intrinsics=a.depth_intrinsics,
            )
        )
    return pairs, np.asarray(records[0].intrinsics)  # every 7-Scenes record has K


def focal_study(
    root: Path, stride: int = 40, gap: int = 10, until: int | None = None
) -> dict[str, Any]:
    """The focal length that best explains the frames, against the shipped K's. ``until``
    keeps the pairs to a map's own frames, so that no query frame calibrates the camera."""
    pairs, K = frame_pairs(root, stride, gap, until)
    if not pairs:
        raise DatasetError(
            f"no frame pairs with depth, poses and {MIN_PAIR_MATCHES} matches: lower --stride "
            "or --gap, or raise --until"
        )
    focal, median = estimate_focal(pairs, K)
    shipped = float(np.median(reprojection_errors(pairs, K)))
    at_525 = float(np.median(reprojection_errors(pairs, intrinsics_with_focal(K, 525.0))))
    return {
        "until": until,
        "pairs": len(pairs),
        "matches": int(sum(len(p.pixels_a) for p in pairs)),
        "shipped_focal": float(K[0, 0]),
        "shipped_median_px": shipped,
        "median_px_at_525": at_525,
        "estimated_focal": focal,
        "estimated_median_px": median,
    }
