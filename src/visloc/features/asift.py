"""ASIFT: SIFT over simulated affine views (tilts t, rotations φ), via cv2.AffineFeature.

OpenCV rotates the image by φ, blurs along x with σ = c·sqrt(t² - 1), subsamples x by 1/t,
runs the backend (SIFT) and maps the keypoints back. Tilts are t = tilt_step^k for
k = min_tilt..max_tilt; rotations step by rotate_step_base / t degrees.

Each view can run as its own task (the paper's first MapReduce layer): :func:`affine_views`
lists them exactly as OpenCV does, :func:`detect_views` runs some through ``setViewParams``, and
the union over all views is the same feature set as one ``cv2.AffineFeature`` call.
"""

from __future__ import annotations

import cv2
import numpy as np

from visloc.engine.executor import Executor
from visloc.features.options import AsiftOptions, SiftOptions
from visloc.features.sift import features_from_table, keypoints_to_arrays, sift_detector
from visloc.types import Features


def affine_views(options: AsiftOptions) -> list[tuple[float, float]]:
    """The (tilt, rotation in degrees) of every simulated view, in OpenCV's order.

    Computed in float32 like ``AffineFeature``'s constructor, so a view list run view by view
    reproduces its output bit for bit.
    """
    f32 = np.float32
    views: list[tuple[float, float]] = []
    level = options.min_tilt
    if level == 0:
        views.append((1.0, 0.0))
        level = 1
    tilt = f32(1.0)
    for _ in range(level, options.max_tilt + 1):
        tilt = f32(tilt * f32(options.tilt_step))
        step = f32(f32(options.rotate_step_base) / tilt)
        count = int(np.floor(f32(180.0) / step))
        if f32(count * step) == f32(180.0):
            count -= 1
        views.extend((float(tilt), float(f32(step * j))) for j in range(count + 1))
    return views


def detect_views(
    gray: np.ndarray, sift: SiftOptions, views: list[tuple[float, float]], per_view: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT in the given simulated views: a (N, 5) keypoint table (x, y, size, angle,
    response, in image pixels) and (N, 128) float32 descriptors, in OpenCV's order.

    Plain arrays in and out, so the task can run in a thread, a process or a cluster worker.
    The views are set explicitly (``setViewParams``): OpenCV's constructor refuses
    ``max_tilt = 0``, which is plain SIFT, the baseline ASIFT is compared with. At most
    ``per_view`` features per view, strongest first (0: all).
    """
    detector = cv2.AffineFeature_create(sift_detector(sift, per_view))  # type: ignore[attr-defined]
    detector.setViewParams([t for t, _ in views], [r for _, r in views])
    return keypoints_to_arrays(*detector.detectAndCompute(gray, None))


def _detect_group(
    views: list[tuple[float, float]], gray: np.ndarray, sift: SiftOptions, per_view: int
) -> tuple[np.ndarray, np.ndarray]:
    return detect_views(gray, sift, views, per_view)


#: The shortest side a simulated view may have: a tilt that would squeeze the image below it
#: is skipped (OpenCV refuses a view squeezed to nothing, and SIFT finds nothing in a sliver).
MIN_VIEW_SIDE = 16


def views_for_size(
    views: list[tuple[float, float]], shape: tuple[int, ...]
) -> list[tuple[float, float]]:
    """The views whose tilt leaves at least :data:`MIN_VIEW_SIDE` pixels of the image's
    shorter side (all of them on any ordinary photo; none on a 1-pixel-wide strip)."""
    short = min(shape[:2])
    return [(tilt, angle) for tilt, angle in views if short >= MIN_VIEW_SIDE * tilt]


def extract_asift(
    gray: np.ndarray,
    sift: SiftOptions,
    options: AsiftOptions,
    executor: Executor | None = None,
) -> Features:
    """ASIFT features of a grey image (uint8 descriptors, strongest first).

    Without an executor (or with ``options.views_per_task`` 0) one ``cv2.AffineFeature`` call
    runs every view, spread over OpenCV's own threads; with one, each group of
    ``views_per_task`` views is a task on the executor.
    """
    views = views_for_size(affine_views(options), gray.shape)
    per_view = options.max_features_per_view
    if not views:
        return features_from_table(np.zeros((0, 5), np.float32), None)
    if executor is None or options.views_per_task <= 0:
        features = features_from_table(*detect_views(gray, sift, views, per_view))
    else:
        size = options.views_per_task
        groups = [views[k : k + size] for k in range(0, len(views), size)]
        parts = list(executor.map(_detect_group, groups, gray, sift, per_view))
        features = features_from_table(
            np.concatenate([table for table, _ in parts]),
            np.concatenate([descriptors for _, descriptors in parts]),
        )
    return features.subset(options.max_features or None)
