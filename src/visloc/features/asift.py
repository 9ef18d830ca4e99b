"""ASIFT: SIFT over simulated affine views (tilts t, rotations φ), via cv2.AffineFeature.

OpenCV rotates the image by φ, blurs along x with σ = c·sqrt(t² - 1), subsamples x by 1/t,
runs the backend (SIFT) and maps the keypoints back. Tilts are t = tilt_step^k for
k = min_tilt..max_tilt; rotations step by rotate_step_base / t degrees.
"""

from __future__ import annotations

import cv2
import numpy as np

from visloc.config import AsiftOptions, SiftOptions
from visloc.features.sift import keypoints_to_features


def extract_asift(gray: np.ndarray, sift: SiftOptions, options: AsiftOptions):
    """ASIFT features of a grey image (uint8 descriptors, strongest first)."""
    backend = cv2.SIFT_create(
        nfeatures=sift.n_features,
        nOctaveLayers=sift.n_octave_layers,
        contrastThreshold=sift.contrast_threshold,
        edgeThreshold=sift.edge_threshold,
        sigma=sift.sigma,
    )
    affine = cv2.AffineFeature_create(
        backend, options.max_tilt, options.min_tilt, options.tilt_step, options.rotate_step_base
    )
    keypoints, descriptors = affine.detectAndCompute(gray, None)
    return keypoints_to_features(keypoints, descriptors)
