"""How Algorithm 1's thresholds change the number and size of Places (Tseng et al.).

Run: python bench/colour_places.py [--stride 5]
Signatures of every 5th 7-Scenes frame (the paper's one in five), then the Place count and the
mean images per Place for a grid of thresholds. Prints a Markdown table for docs/results.md.
"""

from __future__ import annotations

import argparse

import numpy as np

from common import data_root, machine
from visloc.features.colour import SegmentOptions, segment_signature
from visloc.io.images import load_image
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.io.layouts.sevenscenes import frames as seven_scenes_frames
from visloc.methods.hierarchical.places import ColourClusterOptions, colour_labels


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--stride", type=int, default=5)
    args = parser.parse_args()
    frames = seven_scenes_frames(
        data_root() / "7scenes-redkitchen", SevenScenesOptions(stride=args.stride)
    )
    signatures = [segment_signature(load_image(f), SegmentOptions()) for f in frames]
    print(f"machine: {machine()}; {len(frames)} frames\n")
    print(
        "| max_distance | max_difference | min_similar | Places | images per Place "
        "| largest Place |"
    )
    print("|---|---|---|---|---|---|")
    for distance in (0.05, 0.1, 0.15):
        for difference in (0.05, 0.1, 0.15):
            for similar in (2, 3, 4, 5, 6):
                labels = colour_labels(
                    signatures, ColourClusterOptions(distance, difference, similar)
                )
                sizes = np.bincount(labels)
                print(
                    f"| {distance} | {difference} | {similar} | {len(sizes)} | "
                    f"{sizes.mean():.1f} | {sizes.max()} |"
                )


if __name__ == "__main__":
    main()
