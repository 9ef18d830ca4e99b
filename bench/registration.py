"""Loop-closure search in scan registration: every pair against a visual-word shortlist.

Run: python bench/registration.py
Registers every 20th and every 10th 7-Scenes frame without poses, trying loop closures with
all earlier scans (quadratic) or with each scan's 8 most similar earlier scans (tf-idf on a
global vocabulary). Prints a Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import dataclasses
import time

from common import data_root, machine
from visloc.engine import LocalExecutor
from visloc.features.options import FeatureSettings
from visloc.io.layouts import read_dataset
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.extract import extract_image
from visloc.mapping.register import RegistrationOptions, register_images


def main() -> None:
    print(f"machine: {machine()}")
    print("| scans | loop search | pairs tried | loop closures | seconds | ATE RMSE (m) |")
    print("|---|---|---|---|---|---|")
    for stride in (20, 10):
        dataset = read_dataset(
            "7scenes",
            data_root() / "7scenes-redkitchen",
            SevenScenesOptions(stride=stride, ignore_poses=True),
        )
        with LocalExecutor() as executor:
            extracted = list(
                executor.map(lambda r: extract_image(r, FeatureSettings()), dataset.images)
            )
        for label, up_to in (("all pairs", 10**9), ("8 by visual words", 0)):
            options = dataclasses.replace(RegistrationOptions(), loop_all_pairs_up_to=up_to)
            started = time.perf_counter()
            _, report = register_images(
                [e.features for e in extracted], [e.record.truth_pose for e in extracted], options
            )
            seconds = time.perf_counter() - started
            print(
                f"| {len(extracted)} | {label} | {report['loop_pairs_tried']:,} | "
                f"{report['loop_closures']} | {seconds:.1f} | {report['error']['ate_rmse_m']:.3f} |"
            )


if __name__ == "__main__":
    main()
