"""Worker threads against the libraries' own threads: leave-one-out match counts on a
40-image 7-Scenes map (BLAS), and a build's feature extraction of ie-tower gallery images
(OpenCV's SIFT).

Run: cd bench && python threads.py [--extraction 400] [--rounds 3]
The local executor's threads each run matrix products and SIFT passes; letting BLAS or OpenCV
start their own threads inside each of them oversubscribes the CPUs. Prints Markdown tables
for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from contextlib import contextmanager

import cv2
from threadpoolctl import threadpool_limits

import visloc.engine.executor as executor_module
from common import data_root, machine
from visloc.engine import LocalExecutor
from visloc.eval.loo import pairwise_counts
from visloc.features.options import FeatureSettings, SiftOptions
from visloc.features.sift import descriptors_for_matching, extract_sift
from visloc.io.images import load_image, to_gray
from visloc.io.layouts import get_reader
from visloc.io.layouts.csv_index import CsvOptions
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.io.layouts.sevenscenes import frames as seven_scenes_frames
from visloc.mapping.build import extract_dataset
from visloc.methods import configure


class FreeBlasExecutor(LocalExecutor):
    """The local executor without its BLAS limit, for comparison."""

    def map(self, fn, items):
        return self._pool.map(fn, items)


@contextmanager
def blas_only(enabled: bool = True):
    """The pool's limit before OpenCV was held too: BLAS at one thread, OpenCV free."""
    if not enabled:
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def extraction_table(images: int, rounds: int) -> None:
    """A build's extraction (decode, SIFT, hash) of the first ``images`` ie-tower gallery
    images on two pool threads, OpenCV free against held to one thread, in alternating order
    (the file cache is warmed first)."""
    root = data_root() / "ie-tower"
    dataset = get_reader("csv").read(root, CsvOptions(index="metadata.csv", place_column="floor"))
    dataset = dataclasses.replace(dataset, images=dataset.images[:images])
    settings = FeatureSettings()
    held = executor_module.single_threaded_libraries
    variants = {f"free ({cv2.getNumThreads()})": blas_only, "1 (visloc)": held}
    with LocalExecutor(2) as pool:
        extract_dataset(dataset, settings, pool, skip_bad_images=True)
    rates: dict[str, list[float]] = {name: [] for name in variants}
    for round_ in range(rounds):
        names = list(variants) if round_ % 2 == 0 else list(reversed(variants))
        for name in names:
            executor_module.single_threaded_libraries = variants[name]
            with LocalExecutor(2) as pool:
                started = time.perf_counter()
                kept, _ = extract_dataset(dataset, settings, pool, skip_bad_images=True)
                rates[name].append(len(kept) / (time.perf_counter() - started))
    executor_module.single_threaded_libraries = held
    print(f"\n{images} ie-tower gallery images, 2 pool threads, {rounds} rounds\n")
    print("| OpenCV threads per SIFT pass | images/s (each round) | median |")
    print("|---|---|---|")
    for name, values in rates.items():
        each = " / ".join(f"{v:.1f}" for v in values)
        print(f"| {name} | {each} | {statistics.median(values):.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--extraction", type=int, default=400, help="ie-tower images (0: skip)")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    frames = seven_scenes_frames(data_root() / "7scenes-redkitchen", SevenScenesOptions(stride=20))
    descriptors = [
        descriptors_for_matching(
            extract_sift(to_gray(load_image(f)), SiftOptions()).descriptors, False
        )
        for f in frames
    ]
    options = configure("thesis-sift").options.matching
    print(
        f"machine: {machine()}; {len(frames)} images, {len(frames) * (len(frames) - 1) // 2} "
        "pairs\n"
    )
    print("| pool threads | BLAS threads per product | seconds | relative |")
    print("|---|---|---|---|")
    runs = [
        ("2", "free (2)", FreeBlasExecutor(2), None),
        ("2", "1 (visloc)", LocalExecutor(2), None),
        ("1", "free (2)", LocalExecutor(1), None),
        ("1", "1", LocalExecutor(1), 1),
    ]
    baseline = None
    for pool, blas, executor, limit in runs:
        with executor:
            started = time.perf_counter()
            if limit:
                with threadpool_limits(limit, user_api="blas"):
                    pairwise_counts(descriptors, options, executor)
            else:
                pairwise_counts(descriptors, options, executor)
            seconds = time.perf_counter() - started
        baseline = baseline or seconds
        print(f"| {pool} | {blas} | {seconds:.2f} | {seconds / baseline:.2f} |")
    if args.extraction:
        extraction_table(args.extraction, args.rounds)


if __name__ == "__main__":
    main()
