import numpy as np
import pytest

from visloc.features.colour import (
    SegmentOptions,
    SegmentSignature,
    dissimilarities,
    expanded_histograms,
    hue_bins,
    hue_degrees,
    matching_segments,
    segment_signature,
)
from visloc.methods.hierarchical.places import ColourClusterOptions, colour_labels


def _rgb(*pixels):
    return np.array([pixels], dtype=np.uint8)


def test_hue_formula_on_primaries_and_mixtures():
    hue = hue_degrees(
        _rgb((255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255), (0, 255, 255))
    )
    assert hue[0] == pytest.approx([0, 120, 240, 60, 300, 180])


def test_grey_has_no_hue_and_goes_to_the_achromatic_bin():
    image = _rgb((128, 128, 128), (0, 0, 0), (200, 190, 195), (255, 0, 0), (0, 0, 255))
    assert np.isnan(hue_degrees(image)[0, :2]).all()
    # 8 hue bins of 45°; (200,190,195) has saturation 0.026 < 0.1: achromatic bin 8.
    assert hue_bins(image, 8, 0.1)[0].tolist() == [8, 8, 8, 0, 5]


def test_expanded_histogram_normalises_by_segment_area():
    # A 2x4 image: segment 0 is the left half, segment 1 the right half.
    labels = np.array([[0, 0, 1, 1], [0, 0, 1, 1]])
    bins = np.array([[0, 1, 1, 1], [0, 0, 1, 1]])
    area, centroids, histograms = expanded_histograms(labels, bins, 2)
    assert area.tolist() == [4, 4]
    x = (np.arange(4) + 0.5) / 4  # normalised pixel-centre coordinates
    y = (np.arange(2) + 0.5) / 2
    assert centroids[0] == pytest.approx([(x[0] + x[1]) / 2, 0.5])
    # Segment 0, bin 0 holds (0,0), (0,1), (1,1) as (row, col): sum x / area 4.
    assert histograms[0] == pytest.approx(
        [
            (x[0] + x[0] + x[1]) / 4,
            (y[0] + y[1] + y[1]) / 4,  # bin 0
            x[1] / 4,
            y[0] / 4,  # bin 1
        ]
    )
    assert histograms[1] == pytest.approx([0, 0, (2 * x[2] + 2 * x[3]) / 4, 0.5])


def test_dissimilarity_is_euclidean_over_all_bins():
    a = np.array([[0.1, 0.2, 0.3, 0.4]])
    b = np.array([[0.1, 0.2, 0.3, 0.4], [0.4, 0.6, 0.3, 0.4]])
    assert dissimilarities(a, b)[0] == pytest.approx([0.0, 0.5])


def test_segment_signature_of_a_two_colour_image():
    image = np.zeros((240, 320, 3), np.uint8)
    image[:, :160] = (200, 30, 30)
    image[:, 160:] = (30, 30, 200)
    signature = segment_signature(image, SegmentOptions(n_bins=8, n_segments=3))
    # Two big halves, then thin seams along the boundary; the S largest are kept, largest first.
    assert len(signature.centroids) == 3
    assert signature.areas[:2].tolist() == [signature.areas[0]] * 2
    assert signature.areas[0] > 100 * signature.areas[2]
    centroids = sorted(signature.centroids[:2].tolist())
    assert centroids[0] == pytest.approx([0.25, 0.5], abs=0.01)
    assert signature.histograms.shape == (3, 18)  # 8 hue bins + achromatic, x and y


def _sig(centroids, histograms):
    return SegmentSignature(
        np.array(centroids, np.float32),
        np.array(histograms, np.float32),
        np.ones(len(centroids), np.float32),
    )


def test_algorithm_1_similarity_and_clustering():
    a = _sig([[0.2, 0.2], [0.8, 0.8]], [[0.1, 0.1], [0.5, 0.5]])
    b = _sig([[0.21, 0.2], [0.8, 0.3]], [[0.12, 0.1], [0.5, 0.5]])
    # Only (a0, b0) is both close (0.01 < 0.1) and alike (0.02 < 0.1).
    assert matching_segments(a, b, 0.1, 0.1) == 1
    far = _sig([[0.5, 0.5]], [[0.9, 0.9]])
    options = ColourClusterOptions(max_distance=0.1, max_difference=0.1, min_similar=0)
    assert colour_labels([a, b, a, far, far], options).tolist() == [0, 0, 0, 1, 1]
