"""Colour-segment signatures (Tseng et al.): Felzenszwalb segments, hue, expanded histograms.

An image is scaled to the working size (320x240), segmented with Felzenszwalb-Huttenlocher
graph segmentation (scikit-image), and each of its S largest segments is described by

* its centroid (x, y), in image-normalised coordinates (x / width, y / height, both in [0, 1]);
* its **expanded colour histogram** A = (a_x^1, a_y^1, ..., a_x^n, a_y^n): for hue bin i,
  ``a_x^i = sum of x over the segment's pixels in bin i / the segment's area`` (pixel count),
  and likewise a_y^i. That is the bin's mean x weighted by the share of the segment in the bin,
  so A carries both where in the segment each colour lies and how much of it there is.

Hue is the HSI hue ``H = arccos(((R-G) + (R-B)) / 2 / sqrt((R-G)^2 + (R-B)(G-B)))``, with
``H = 360 - H`` where B > G. Grey pixels have no hue (the denominator vanishes as R = G = B):
pixels whose HSI saturation ``1 - 3 min(R,G,B) / (R+G+B)`` is below ``achromatic_saturation``
go to an extra, achromatic bin (index n), so white walls and dark floors still count; the
histogram therefore has n + 1 bins and 2(n + 1) numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from visloc.config import bounded


@dataclass(frozen=True)
class SegmentOptions:
    """Colour-segment signatures (Tseng et al.): segmentation and expanded colour histograms."""

    width: int = bounded(320, 8, 4096)
    height: int = bounded(240, 8, 4096)
    #: Felzenszwalb-Huttenlocher: Gaussian sigma, the scale k and the minimum segment size.
    sigma: float = bounded(0.5, 0.0, 100.0)
    k: float = bounded(500.0, 0.0, 1e6)
    min_size: int = bounded(50, 1, 1_000_000)
    #: The S largest segments are kept per image.
    n_segments: int = bounded(12, 1, 1000)
    #: Hue bins (plus one achromatic bin for pixels below this HSI saturation).
    n_bins: int = bounded(8, 1, 360)
    achromatic_saturation: float = bounded(0.1, 0.0, 1.0)


@dataclass(frozen=True)
class SegmentSignature:
    """The S largest segments of one image: centroids (S, 2) and histograms (S, 2(n+1))."""

    centroids: np.ndarray
    histograms: np.ndarray
    areas: np.ndarray  # pixels at the working size


def hue_degrees(rgb: np.ndarray) -> np.ndarray:
    """HSI hue in degrees [0, 360) per pixel; NaN where the pixel is exactly grey."""
    r, g, b = (rgb[..., c].astype(np.float64) for c in range(3))
    numerator = ((r - g) + (r - b)) / 2.0
    denominator = np.sqrt((r - g) ** 2 + (r - b) * (g - b))
    with np.errstate(invalid="ignore", divide="ignore"):
        cosine = np.where(denominator > 0, numerator / denominator, np.nan)
    hue = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    hue = np.where(b > g, 360.0 - hue, hue)
    return np.where(hue >= 360.0, 0.0, hue)


def hsi_saturation(rgb: np.ndarray) -> np.ndarray:
    """HSI saturation 1 - 3 min(R, G, B) / (R + G + B), 0 for black."""
    values = rgb.astype(np.float64)
    total = values.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        saturation = 1.0 - 3.0 * values.min(axis=-1) / total
    return np.where(total > 0, saturation, 0.0)


def hue_bins(rgb: np.ndarray, n_bins: int, achromatic_saturation: float) -> np.ndarray:
    """Bin index per pixel: 0..n-1 by hue, n for achromatic (grey, or nearly) pixels."""
    hue = hue_degrees(rgb)
    chromatic = np.isfinite(hue) & (hsi_saturation(rgb) >= achromatic_saturation)
    bins = np.full(hue.shape, n_bins, dtype=np.int64)
    bins[chromatic] = np.minimum((hue[chromatic] * n_bins / 360.0).astype(np.int64), n_bins - 1)
    return bins


def expanded_histograms(
    labels: np.ndarray, bins: np.ndarray, n_bins: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per segment label: area (L,), centroid (L, 2) and expanded histogram (L, 2 n_bins).

    Coordinates are normalised by the image width and height. One bincount per quantity: no
    loop over pixels or segments.
    """
    height, width = labels.shape
    ys, xs = np.mgrid[0:height, 0:width]
    x = ((xs + 0.5) / width).ravel()
    y = ((ys + 0.5) / height).ravel()
    flat = labels.ravel()
    n_labels = int(flat.max()) + 1
    area = np.bincount(flat, minlength=n_labels).astype(np.float64)
    centroids = np.stack(
        [np.bincount(flat, x, n_labels) / area, np.bincount(flat, y, n_labels) / area], axis=1
    )
    cell = flat * n_bins + bins.ravel()
    size = n_labels * n_bins
    sum_x = np.bincount(cell, x, size).reshape(n_labels, n_bins) / area[:, None]
    sum_y = np.bincount(cell, y, size).reshape(n_labels, n_bins) / area[:, None]
    histograms = np.stack([sum_x, sum_y], axis=2).reshape(n_labels, 2 * n_bins)
    return area, centroids, histograms


def segment_signature(rgb: np.ndarray, options: SegmentOptions) -> SegmentSignature:
    """The colour-segment signature of an RGB image (see the module docstring)."""
    working = cv2.resize(rgb, (options.width, options.height), interpolation=cv2.INTER_AREA)
    # Imported here: scikit-image's import costs every CLI command ~0.4 s, and only the
    # hierarchical method segments images.
    from skimage.segmentation import felzenszwalb

    labels = felzenszwalb(
        working, scale=options.k, sigma=options.sigma, min_size=options.min_size
    ).astype(np.int64)
    total_bins = options.n_bins + 1
    bins = hue_bins(working, options.n_bins, options.achromatic_saturation)
    area, centroids, histograms = expanded_histograms(labels, bins, total_bins)
    keep = np.argsort(-area, kind="stable")[: options.n_segments]
    return SegmentSignature(
        centroids[keep].astype(np.float32),
        histograms[keep].astype(np.float32),
        area[keep].astype(np.float32),
    )


def dissimilarities(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """dissimilarity(A, B) = sqrt(sum_i (a_x^i - b_x^i)^2 + (a_y^i - b_y^i)^2), all pairs."""
    diff = a[:, None, :].astype(np.float64) - b[None, :, :].astype(np.float64)
    distances: np.ndarray = np.sqrt((diff**2).sum(axis=2))
    return distances


def matching_segments(
    a: SegmentSignature, b: SegmentSignature, max_distance: float, max_difference: float
) -> int:
    """Algorithm 1's sim: pairs (h, k) with close centroids and similar histograms."""
    if len(a.centroids) == 0 or len(b.centroids) == 0:
        return 0
    close = dissimilarities(a.centroids, b.centroids) < max_distance
    alike = dissimilarities(a.histograms, b.histograms) < max_difference
    return int(np.count_nonzero(close & alike))
