"""Local feature extraction, through the feature seam (:mod:`visloc.features.registry`)."""

from __future__ import annotations

import numpy as np

from visloc.engine.executor import Executor
from visloc.errors import IncompatibleMapError
from visloc.features.options import EXTRACTOR, AsiftOptions, FeatureSettings
from visloc.features.registry import local_feature
from visloc.io.images import limit_size, to_gray
from visloc.types import Features


def extract_features(
    rgb: np.ndarray,
    settings: FeatureSettings,
    affine: AsiftOptions | None = None,
    executor: Executor | None = None,
) -> Features:
    """The settings' local features of an RGB image at the working resolution, keypoints in
    original pixels; with ``affine``, ASIFT (SIFT only), whose simulated views run as tasks on
    ``executor``."""
    working, scale = limit_size(to_gray(rgb), settings.image.max_side)
    if affine is None:
        feature = local_feature(settings.extractor)
        features = feature.describe(working, getattr(settings, feature.section))
    else:
        if settings.extractor != EXTRACTOR:
            raise IncompatibleMapError(
                f"ASIFT simulates views for {EXTRACTOR!r} features, not {settings.extractor!r}"
            )
        from visloc.features.asift import extract_asift

        features = extract_asift(working, settings.sift, affine, executor)
    if scale == 1.0:
        return features
    keypoints = features.keypoints.copy()
    keypoints[:, :3] /= scale
    return Features(keypoints, features.descriptors)
