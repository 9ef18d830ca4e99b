"""The hierarchical method's Places (Tseng et al.'s Algorithm 1): a sequence split wherever an
image shares too few colour segments with the current Place's images."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visloc.config import bounded
from visloc.features.colour import SegmentSignature, matching_segments
from visloc.io.layouts import PlaceSpec
from visloc.methods.indexing import PlaceLabels


@dataclass(frozen=True)
class ColourClusterOptions:
    """Algorithm 1's thresholds: centroid distance, histogram dissimilarity, similar segments."""

    max_distance: float = bounded(0.1, 0.0, 10.0)
    max_difference: float = bounded(0.1, 0.0, 10.0)
    min_similar: int = bounded(4, 0, 10_000)


def colour_places(signatures: list[SegmentSignature], options: ColourClusterOptions) -> PlaceLabels:
    """Places by Algorithm 1 over the images' colour signatures (in image order)."""
    labels = colour_labels(signatures, options)
    names = [f"place-{k:03d}" for k in range(int(labels.max()) + 1)] if len(labels) else []
    places = [
        PlaceSpec(
            name, description=f"colour cluster {k}", attributes={"images": int((labels == k).sum())}
        )
        for k, name in enumerate(names)
    ]
    return PlaceLabels(labels, names, places)


def colour_labels(signatures: list[SegmentSignature], options: ColourClusterOptions) -> np.ndarray:
    """Algorithm 1 (Tseng et al.): the Place label (0, 1, ...) of each image of a sequence.

    Each new image is compared with the images of the current Place:
    ``sim = #{(h, k): |centroid_h - centroid_k| < max_distance and
    dissimilarity(hist_h, hist_k) < max_difference}`` over the segments h of the new image and
    k of the compared one. The image joins the current Place when its best sim over the Place's
    images exceeds ``min_similar`` (thr_sim); otherwise it starts a new Place.
    """
    labels = np.zeros(len(signatures), dtype=np.int64)
    members: list[int] = [0] if signatures else []
    for i in range(1, len(signatures)):
        best = max(
            matching_segments(
                signatures[i], signatures[j], options.max_distance, options.max_difference
            )
            for j in members
        )
        if best > options.min_similar:
            labels[i] = labels[i - 1]
            members.append(i)
        else:
            labels[i] = labels[i - 1] + 1
            members = [i]
    return labels
