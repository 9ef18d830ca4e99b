"""ASIFT views as executor tasks against one cv2.AffineFeature call, on 7-Scenes frames.

Run: python bench/asift.py
One call runs all 43 simulated views on OpenCV's own threads; the task variants hand groups of
views to visloc's local executor (threads) or to a local Ray cluster (processes; the image is
shared through the object store). Every variant must give the same features; prints a
Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import dataclasses
from contextlib import closing

import numpy as np

from common import data_root, machine, median_ms
from visloc.engine import create_executor
from visloc.features.asift import affine_views, extract_asift
from visloc.features.options import AsiftOptions, SiftOptions
from visloc.io.images import load_image, to_gray
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.io.layouts.sevenscenes import frames as seven_scenes_frames

REPEATS = 3


def main() -> None:
    frames = seven_scenes_frames(
        data_root() / "7scenes-redkitchen", SevenScenesOptions(stride=200, offset=7)
    )
    grays = [to_gray(load_image(f)) for f in frames]
    sift, options = SiftOptions(), AsiftOptions()
    print(
        f"machine: {machine()}; {len(grays)} frames of {grays[0].shape[1]}x{grays[0].shape[0]}, "
        f"{len(affine_views(options))} views, median of {REPEATS}"
    )
    reference = [
        extract_asift(g, sift, dataclasses.replace(options, views_per_task=0)) for g in grays
    ]
    print("| variant | executor | workers | ms per frame | ratio to one call | features |")
    print("|---|---|---|---|---|---|")
    baseline = None
    for label, per_task, kind, workers in [
        ("one cv2.AffineFeature call", 0, "local", 1),
        ("1 view per task", 1, "local", 1),
        ("1 view per task", 1, "local", 2),
        ("4 views per task", 4, "local", 2),
        ("11 views per task", 11, "local", 2),
        ("1 view per task", 1, "ray", 2),
        ("4 views per task", 4, "ray", 2),
    ]:
        chosen = dataclasses.replace(options, views_per_task=per_task)
        with closing(create_executor(kind, workers)) as executor:
            results = [extract_asift(g, sift, chosen, executor) for g in grays]
            for got, want in zip(results, reference, strict=True):
                assert np.array_equal(got.descriptors, want.descriptors), label
            ms = median_ms(
                lambda chosen=chosen, executor=executor: [
                    extract_asift(g, sift, chosen, executor) for g in grays
                ],
                REPEATS,
            ) / len(grays)
        baseline = baseline or ms
        count = int(np.mean([len(r) for r in results]))
        print(f"| {label} | {kind} | {workers} | {ms:.0f} | {ms / baseline:.2f} | {count:,} |")


if __name__ == "__main__":
    main()
