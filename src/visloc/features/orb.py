"""ORB keypoints described by TEBLID, a learned binary descriptor (Suárez et al., 2021) that
ships with opencv-contrib: 5-8 times cheaper to extract than SIFT on ordinary images
(docs/benchmarks.md).

Descriptors are stored as OpenCV gives them (32 bytes, 256 bits) and compared by Hamming
distance: as unit rows each bit becomes ±1/√256, so that the squared Euclidean distance of two
rows is 4/256 times the Hamming distance of their descriptors, exactly.
"""

from __future__ import annotations

import cv2
import numpy as np

from visloc.features.options import OrbOptions
from visloc.features.registry import LocalFeature
from visloc.features.sift import features_from_table, keypoints_to_arrays
from visloc.types import Features

#: TEBLID's sampling window for ORB keypoints (OpenCV's documented scale for ORB).
TEBLID_SCALE = 1.0
DESCRIPTOR_BYTES = 32


def fast_thresholds(options: OrbOptions) -> list[int]:
    """The FAST thresholds tried in turn: the configured one, then halved down to the floor
    while an image has fewer than ``target_features`` (just the first when off)."""
    thresholds = [options.fast_threshold]
    if options.target_features > 0:
        while thresholds[-1] // 2 >= options.min_fast_threshold:
            thresholds.append(thresholds[-1] // 2)
    return thresholds


def pyramid_levels(shape: tuple[int, ...], options: OrbOptions) -> int:
    """ORB's pyramid levels that keep more than the border on each side of the shorter side
    (OpenCV fails on a level shrunk to nothing: a 1x2048 strip); 0 when not even the image
    itself does."""
    shorter = min(shape[:2])
    sides = shorter / options.scale_factor ** np.arange(options.n_levels)
    return int((np.round(sides) > 2 * options.edge_threshold + 1).sum())


def extract_orb_teblid(gray: np.ndarray, options: OrbOptions) -> Features:
    """ORB keypoints (at most ``n_features``, lower FAST thresholds tried while too few are
    found) with TEBLID descriptors, strongest Harris response first."""
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"ORB needs a uint8 grey image, got {gray.dtype} {gray.shape}")
    levels = pyramid_levels(gray.shape, options)
    if levels == 0:
        return features_from_table(np.zeros((0, 5), np.float32), None, DESCRIPTOR_BYTES)
    describer = cv2.xfeatures2d.TEBLID_create(TEBLID_SCALE)  # type: ignore[attr-defined]
    thresholds = fast_thresholds(options)
    for threshold in thresholds:
        detector = cv2.ORB_create(  # type: ignore[attr-defined]
            nfeatures=options.n_features,
            scaleFactor=options.scale_factor,
            nlevels=levels,
            edgeThreshold=options.edge_threshold,
            fastThreshold=threshold,
        )
        keypoints = detector.detect(gray, None)
        if len(keypoints) >= options.target_features or threshold == thresholds[-1]:
            break
    if not keypoints:
        return features_from_table(np.zeros((0, 5), np.float32), None, DESCRIPTOR_BYTES)
    table, descriptors = keypoints_to_arrays(*describer.compute(gray, keypoints))
    return features_from_table(table, descriptors, DESCRIPTOR_BYTES)


def binary_unit_rows(descriptors: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Packed binary descriptors (N, B bytes) as float32 rows of ±scale/√(8B): unit rows whose
    squared distance is 4/(8B) times the Hamming distance (times ``scale``²)."""
    bits = np.unpackbits(np.ascontiguousarray(descriptors, np.uint8), axis=1)
    step = np.float32(scale / np.sqrt(bits.shape[1] if bits.shape[1] else 1))
    rows = bits.astype(np.float32)
    rows *= 2 * step
    rows -= step
    return rows


FEATURE = LocalFeature(
    name="orb-teblid",
    description="ORB keypoints with 256-bit TEBLID descriptors, matched by Hamming distance",
    section="orb",
    describe=extract_orb_teblid,
    unit_rows=binary_unit_rows,
    descriptor_bytes=DESCRIPTOR_BYTES,
    distance_power=1.0,
    metric="hamming",
)
