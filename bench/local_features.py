"""Extraction cost of every registered local feature on images of every shared set, with the
map's default settings (the working resolution, each extractor's budget), interleaved image by
image in one run so that the machine's drift falls on all of them alike.

    cd bench && python local_features.py [--every 25]

Prints, per set: images, and for each feature the median features kept, the median and total
extraction time, and the ratio of its median time to SIFT's; then the process's resident
memory.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common import image_sets, machine, resident_mib
from visloc.features import extract_features
from visloc.features.options import FeatureSettings
from visloc.features.registry import feature_names
from visloc.io.images import load_image


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--every", type=int, default=25, help="Every N-th image of each set.")
    args = parser.parse_args()
    names = feature_names()
    settings = {name: FeatureSettings(extractor=name) for name in names}
    print(f"machine: {machine()}")
    header = " | ".join(f"{n} features / median ms / total s" for n in names)
    print(f"| set | images | {header} | median ms over sift |")
    print("|---|---|" + "---|" * len(names) + "---|")
    for set_name, paths in image_sets(args.every).items():
        times: dict[str, list[float]] = {n: [] for n in names}
        counts: dict[str, list[int]] = {n: [] for n in names}
        for path in paths:
            rgb = load_image(path)
            for name in names:
                started = time.perf_counter()
                features = extract_features(rgb, settings[name])
                times[name].append(time.perf_counter() - started)
                counts[name].append(len(features))
        cells = " | ".join(
            f"{np.median(counts[n]):.0f} / {np.median(times[n]) * 1000:.1f} / {sum(times[n]):.1f}"
            for n in names
        )
        ratios = ", ".join(
            f"{n} {np.median(times[n]) / np.median(times[names[0]]):.2f}x" for n in names[1:]
        )
        print(f"| {set_name} | {len(paths)} | {cells} | {ratios} |", flush=True)
    print(f"resident memory: {resident_mib():.0f} MiB")


if __name__ == "__main__":
    main()
