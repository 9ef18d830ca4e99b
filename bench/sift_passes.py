"""SIFT's lower contrast thresholds: one pass at the floor, filtered (what extract_sift does),
against one pass per threshold of the ladder (what it did), on images of every shared set.

    cd bench && python sift_passes.py [--every 25]

For each image: are the features identical (keypoints and descriptors; the images that are not
are listed with both feature counts), how many passes the ladder needed, and both times,
measured interleaved in one run. Prints the totals, the median per ie-tower query image, and
the ladder's pass counts on ie-tower.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import cv2
import numpy as np

from common import image_sets, machine
from visloc.features.options import SiftOptions
from visloc.features.sift import (
    contrast_thresholds,
    extract_sift,
    keypoints_to_features,
    sift_detector,
)
from visloc.types import Features


def ladder(gray: np.ndarray, options: SiftOptions) -> tuple[Features, int]:
    """The former extract_sift: a pass per threshold until enough features; and the passes."""
    passes = 0
    for threshold in contrast_thresholds(options):
        tried = dataclasses.replace(options, contrast_threshold=threshold)
        features = keypoints_to_features(*sift_detector(tried).detectAndCompute(gray, None))
        passes += 1
        if len(features) >= options.target_features:
            break
    return features.subset(options.n_features or None), passes


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--every", type=int, default=25, help="Every N-th image of each set.")
    args = parser.parse_args()
    sets = image_sets(args.every)
    options = SiftOptions()
    print(f"machine: {machine()}")
    print("| set | images | identical | ladder s | one floor pass s | median ms ladder / floor |")
    print("|---|---|---|---|---|---|")
    totals = np.zeros(3)
    for name, paths in sets.items():
        same, before, after, passes, differing = 0, [], [], [], []
        for path in paths:
            gray = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2GRAY)
            started = time.perf_counter()
            old, needed = ladder(gray, options)
            middle = time.perf_counter()
            new = extract_sift(gray, options)
            before.append(middle - started)
            after.append(time.perf_counter() - middle)
            passes.append(needed)
            identical = np.array_equal(old.keypoints, new.keypoints) and np.array_equal(
                old.descriptors, new.descriptors
            )
            same += identical
            if not identical:
                differing.append(f"{path.name} ({len(old)} / {len(new)} features)")
        totals += (len(paths), same, 0)
        print(
            f"| {name} | {len(paths)} | {same} | {sum(before):.1f} | {sum(after):.1f} | "
            f"{np.median(before) * 1000:.0f} / {np.median(after) * 1000:.0f} |",
            flush=True,
        )
        if differing:
            print(f"  not identical (ladder / floor pass): {', '.join(differing)}")
        if name == "ie-tower queries":
            counts = np.bincount(passes, minlength=5)[1:]
            print(
                f"  ladder passes on {name}: "
                + ", ".join(f"{k + 1}: {c}" for k, c in enumerate(counts))
            )
    print(f"identical on {int(totals[1])} of {int(totals[0])} images")


if __name__ == "__main__":
    main()
