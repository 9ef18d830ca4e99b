"""Geometric verification of tentative matches between two images (OpenCV USAC MAGSAC++).

A match survives when it agrees with one two-view model: a fundamental matrix (any rigid
scene, any camera motion) or a homography (a plane, or a camera that only turned). Repetitive
structure — the same door on every floor — gives many raw matches; only the ones that agree
geometrically count.
"""

from __future__ import annotations

from typing import Any, Literal

import cv2
import numpy as np

from visloc.features.registry import LocalFeature
from visloc.matching import hamming
from visloc.matching.nn import mutual_matches
from visloc.matching.options import MatchOptions
from visloc.matching.places import matchable_unit
from visloc.types import Features

Model = Literal["fundamental", "homography", "none"]

#: Fewer matches than this cannot support a model (8 for the fundamental matrix).
MIN_MATCHES = {"fundamental": 8, "homography": 4, "none": 0}


def geometric_inliers(
    points_a: np.ndarray,
    points_b: np.ndarray,
    model: Model = "fundamental",
    *,
    threshold_px: float = 3.0,
    iterations: int = 2000,
    seed: int = 0,
) -> np.ndarray:
    """Boolean mask of the matches (rows of ``points_a`` <-> ``points_b``, pixels) that agree
    with one model; all False when there are too few matches or no model is found."""
    n = len(points_a)
    if model == "none":
        return np.ones(n, dtype=bool)
    if n < MIN_MATCHES[model]:
        return np.zeros(n, dtype=bool)
    a = np.ascontiguousarray(points_a, np.float64).reshape(-1, 1, 2)
    b = np.ascontiguousarray(points_b, np.float64).reshape(-1, 1, 2)
    cv2.setRNGSeed(seed)
    try:
        if model == "fundamental":
            _, mask = cv2.findFundamentalMat(a, b, cv2.USAC_MAGSAC, threshold_px, 0.999, iterations)
        else:
            _, mask = cv2.findHomography(
                a, b, cv2.USAC_MAGSAC, threshold_px, maxIters=iterations, confidence=0.999
            )
    except cv2.error:  # degenerate samples (all points on a line, repeated points)
        return np.zeros(n, dtype=bool)
    if mask is None:
        return np.zeros(n, dtype=bool)
    return mask.ravel().astype(bool)


def verified_matches(
    keypoints_a: np.ndarray,
    unit_a: np.ndarray,
    keypoints_b: np.ndarray,
    unit_b: np.ndarray,
    *,
    ratio_squared: float = 0.64,
    model: Model = "fundamental",
    threshold_px: float = 3.0,
    binary: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mutual ratio-test matches between two images' unit descriptors (e.g. RootSIFT; rows of
    ``unit_a`` index ``keypoints_a``), or with ``binary`` their packed bits compared by Hamming
    distance (:mod:`visloc.matching.hamming`): their row pairs, and which agree with one
    model."""
    if binary:
        rows, columns = hamming.mutual_matches(unit_a, unit_b, ratio_squared)
    else:
        rows, columns = mutual_matches(
            unit_a, unit_b, MatchOptions(ratio_squared=ratio_squared, matcher="brute")
        )
    inliers = geometric_inliers(
        keypoints_a[rows, :2], keypoints_b[columns, :2], model, threshold_px=threshold_px
    )
    return rows, columns, inliers


def verified_feature_matches(
    a: Features, b: Features, feature: LocalFeature, ratio_squared: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`verified_matches` of two images' features as ``feature`` compares them (packed
    bits, or its unit rows; Lowe's ``ratio_squared`` on the scale of its distances)."""
    if feature.binary:
        rows_a, rows_b = a.descriptors, b.descriptors
    else:
        rows_a = matchable_unit(a.descriptors, feature.unit_rows)
        rows_b = matchable_unit(b.descriptors, feature.unit_rows)
    return verified_matches(
        a.keypoints, rows_a, b.keypoints, rows_b,
        ratio_squared=feature.row_ratio(ratio_squared), binary=feature.binary,
    )  # fmt: skip


def verified_inliers(
    keypoints_a: np.ndarray,
    unit_a: np.ndarray,
    keypoints_b: np.ndarray,
    unit_b: np.ndarray,
    **options: Any,
) -> int:
    """How many of :func:`verified_matches` agree with the model."""
    return int(verified_matches(keypoints_a, unit_a, keypoints_b, unit_b, **options)[2].sum())
