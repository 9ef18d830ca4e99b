"""SIFT features from OpenCV, stored as uint8, and the RootSIFT transform."""

from __future__ import annotations

import cv2
import numpy as np

from visloc.config import SiftOptions
from visloc.types import Features


def sift_detector(options: SiftOptions) -> cv2.SIFT:
    """OpenCV's SIFT with the given parameters (also ASIFT's backend)."""
    return cv2.SIFT_create(
        nfeatures=options.n_features,
        nOctaveLayers=options.n_octave_layers,
        contrastThreshold=options.contrast_threshold,
        edgeThreshold=options.edge_threshold,
        sigma=options.sigma,
    )


def extract_sift(gray: np.ndarray, options: SiftOptions) -> Features:
    """Detect and describe SIFT features in a grey image, strongest response first.

    Descriptors come back from OpenCV as whole numbers in [0, 255] held in float32, so the
    uint8 conversion loses nothing.
    """
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"extract_sift needs a uint8 grey image, got {gray.dtype} {gray.shape}")
    keypoints, descriptors = sift_detector(options).detectAndCompute(gray, None)
    return keypoints_to_features(keypoints, descriptors)


def keypoint_table(keypoints) -> np.ndarray:
    """OpenCV keypoints as a (N, 5) float32 table: x, y, size, angle, response."""
    # OpenCV hands keypoints back as Python objects; this one pass turns them into arrays.
    return np.array(
        [(k.pt[0], k.pt[1], k.size, k.angle, k.response) for k in keypoints], dtype=np.float32
    ).reshape(-1, 5)


def keypoints_to_features(keypoints, descriptors) -> Features:
    """OpenCV keypoints and descriptors as Features, sorted by decreasing response."""
    return features_from_table(keypoint_table(keypoints), descriptors)


def features_from_table(table: np.ndarray, descriptors: np.ndarray | None) -> Features:
    """A keypoint table (x, y, size, angle, response) and its descriptors as Features,
    strongest response first."""
    if len(table) == 0 or descriptors is None:
        return Features(np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8))
    order = np.argsort(-table[:, 4], kind="stable")
    return Features(
        keypoints=np.ascontiguousarray(table[order, :4]),
        descriptors=np.clip(np.rint(descriptors[order]), 0, 255).astype(np.uint8),
    )


def rootsift(descriptors: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelović & Zisserman): sqrt of the L1-normalised descriptor, float32.

    Each row has unit L2 norm, so Euclidean distances compare like Hellinger distances of SIFT.
    """
    values = descriptors.astype(np.float32)
    totals = values.sum(axis=1, keepdims=True)
    return np.sqrt(values / np.maximum(totals, 1e-12))


def descriptors_for_matching(descriptors: np.ndarray, use_rootsift: bool) -> np.ndarray:
    """The float32 descriptor array that matching works on."""
    if use_rootsift:
        return rootsift(descriptors)
    return descriptors.astype(np.float32)
