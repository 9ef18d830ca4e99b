"""Local feature extraction."""

from __future__ import annotations

import numpy as np

from visloc.engine.executor import Executor
from visloc.features.options import AsiftOptions, SiftOptions
from visloc.features.sift import extract_sift
from visloc.io.images import ImageOptions, limit_size, to_gray
from visloc.types import Features


def extract_features(
    rgb: np.ndarray,
    image: ImageOptions,
    sift: SiftOptions,
    affine: AsiftOptions | None = None,
    executor: Executor | None = None,
) -> Features:
    """SIFT (or, with ``affine``, ASIFT) features of an RGB image at the working resolution,
    keypoints in original pixels. ASIFT's simulated views run as tasks on ``executor``."""
    working, scale = limit_size(to_gray(rgb), image.max_side)
    if affine is None:
        features = extract_sift(working, sift)
    else:
        from visloc.features.asift import extract_asift

        features = extract_asift(working, sift, affine, executor)
    if scale == 1.0:
        return features
    keypoints = features.keypoints.copy()
    keypoints[:, :3] /= scale
    return Features(keypoints, features.descriptors)
