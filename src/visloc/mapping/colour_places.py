"""Algorithm 1 (Tseng et al.): cut an image sequence into Places by colour-segment similarity.

Each new image is compared with the images of the current Place:
``sim = #{(h, k): |centroid_h - centroid_k| < max_distance and
dissimilarity(hist_h, hist_k) < max_difference}`` over the segments h of the new image and k of
the compared one. The image joins the current Place when its best sim over the Place's images
exceeds ``min_similar`` (thr_sim); otherwise it starts a new Place. Consecutive Places are
joined by an edge.
"""

from __future__ import annotations

import numpy as np

from visloc.config import ColourClusterOptions
from visloc.features.colour import SegmentSignature, matching_segments


def cluster_sequence(
    signatures: list[SegmentSignature], options: ColourClusterOptions
) -> np.ndarray:
    """Place label (0, 1, ...) of each image of a sequence, in order."""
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
