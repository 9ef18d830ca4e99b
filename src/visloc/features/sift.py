"""SIFT features from OpenCV, stored as uint8, and the RootSIFT transform (their unit rows)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from visloc.features.options import SiftOptions
from visloc.features.registry import LocalFeature
from visloc.types import Features

DESCRIPTOR_BYTES = 128


def sift_detector(options: SiftOptions, n_features: int = 0) -> Any:
    """OpenCV's SIFT with the given parameters; ``n_features`` > 0 keeps that many of the
    strongest responses (ties at the cut included) before describing them (ASIFT's backend
    caps each simulated view this way)."""
    return cv2.SIFT_create(  # type: ignore[attr-defined]  # missing from OpenCV's stubs
        nfeatures=n_features,
        nOctaveLayers=options.n_octave_layers,
        contrastThreshold=options.contrast_threshold,
        edgeThreshold=options.edge_threshold,
        sigma=options.sigma,
    )


def contrast_thresholds(options: SiftOptions) -> list[float]:
    """The contrast thresholds tried in turn: the configured one, then halved down to the
    floor while an image has fewer than ``target_features`` (just the first when off)."""
    thresholds = [options.contrast_threshold]
    if options.target_features > 0:
        while thresholds[-1] / 2.0 >= options.min_contrast_threshold - 1e-12:
            thresholds.append(thresholds[-1] / 2.0)
    return thresholds


def extract_sift(gray: np.ndarray, options: SiftOptions) -> Features:
    """Detect and describe SIFT features in a grey image, strongest response first, at most
    ``n_features`` of them (lower contrast thresholds tried while too few are found).

    Descriptors come back from OpenCV as whole numbers in [0, 255] held in float32, so the
    uint8 conversion loses nothing.
    """
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"extract_sift needs a uint8 grey image, got {gray.dtype} {gray.shape}")
    thresholds = contrast_thresholds(options)
    # One pass at the lowest threshold holds every threshold's features: OpenCV keeps an
    # extremum when |contrast| x layers >= the threshold and reports |contrast| as its
    # response, so each threshold's features are a response prefix of that pass (the same
    # keypoints and descriptors as a pass of their own, but for the rare extremum whose
    # sampled value misses OpenCV's pre-filter at the higher threshold while its interpolated
    # contrast passes: docs/benchmarks.md). OpenCV's budget keeps the strongest responses
    # before describing them, so the budgeted pass describes only what is kept.
    floor = dataclasses.replace(options, contrast_threshold=thresholds[-1])
    detector = sift_detector(floor, options.n_features)
    table, descriptors = keypoints_to_arrays(*detector.detectAndCompute(gray, None))
    contrast = table[:, 4] * np.float32(options.n_octave_layers)
    for threshold in thresholds:
        kept = contrast >= np.float32(threshold)
        if kept.sum() >= options.target_features or threshold == thresholds[-1]:
            table, descriptors = table[kept], descriptors[kept]
            break
    return features_from_table(table, descriptors).subset(options.n_features or None)


def keypoint_table(keypoints: Sequence[Any]) -> np.ndarray:
    """OpenCV keypoints as a (N, 5) float32 table: x, y, size, angle, response."""
    # OpenCV hands keypoints back as Python objects; this one pass turns them into arrays.
    return np.array(
        [(k.pt[0], k.pt[1], k.size, k.angle, k.response) for k in keypoints], dtype=np.float32
    ).reshape(-1, 5)


def keypoints_to_arrays(
    keypoints: Sequence[Any], descriptors: np.ndarray | None, width: int = DESCRIPTOR_BYTES
) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's keypoints and descriptors as a keypoint table and a (N, width) array (empty
    ones when nothing was found)."""
    if descriptors is None:
        return np.zeros((0, 5), np.float32), np.zeros((0, width), np.float32)
    return keypoint_table(keypoints), descriptors


def keypoints_to_features(keypoints: Sequence[Any], descriptors: np.ndarray | None) -> Features:
    """OpenCV keypoints and descriptors as Features, sorted by decreasing response."""
    return features_from_table(*keypoints_to_arrays(keypoints, descriptors))


def features_from_table(
    table: np.ndarray, descriptors: np.ndarray | None, width: int = DESCRIPTOR_BYTES
) -> Features:
    """A keypoint table (x, y, size, angle, response) and its descriptors (``width`` columns)
    as uint8 Features, strongest response first.

    Ties are ordered by position, size and angle: one extremum gives a keypoint per dominant
    orientation, all with its response, and OpenCV's budget reorders them.
    """
    if len(table) == 0 or descriptors is None:
        return Features(np.zeros((0, 4), np.float32), np.zeros((0, width), np.uint8))
    order = np.lexsort((table[:, 3], table[:, 2], table[:, 1], table[:, 0], -table[:, 4]))
    return Features(
        keypoints=np.ascontiguousarray(table[order, :4]),
        descriptors=np.clip(np.rint(descriptors[order]), 0, 255).astype(np.uint8),
    )


def rootsift(descriptors: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """RootSIFT (Arandjelović & Zisserman): sqrt of the L1-normalised descriptor, float32,
    times ``scale`` (folded into the normalisation: no extra pass).

    Each row has L2 norm ``scale``, so Euclidean distances compare like Hellinger distances of
    SIFT.
    """
    values = descriptors.astype(np.float32)  # a copy, then worked on in place
    totals = np.maximum(values.sum(axis=1, keepdims=True), 1e-12)
    if scale != 1.0:
        totals /= np.float32(scale) ** 2
    np.divide(values, totals, out=values)
    return np.sqrt(values, out=values)


def descriptors_for_matching(descriptors: np.ndarray, use_rootsift: bool) -> np.ndarray:
    """The float32 descriptor array that matching works on."""
    if use_rootsift:
        return rootsift(descriptors)
    return descriptors.astype(np.float32)


FEATURE = LocalFeature(
    name="sift",
    description="OpenCV SIFT, compared as RootSIFT (Hellinger distance)",
    section="sift",
    describe=extract_sift,
    unit_rows=rootsift,
    descriptor_bytes=DESCRIPTOR_BYTES,
)
