"""Worker threads against BLAS threads: leave-one-out match counts on a 40-image 7-Scenes map.

Run: python bench/threads.py
The local executor's threads each run matrix products; letting BLAS start its own threads
inside each of them oversubscribes the CPUs. Prints a Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import time

from threadpoolctl import threadpool_limits

from common import data_root, machine
from visloc.config import SiftOptions
from visloc.engine import LocalExecutor
from visloc.eval.loo import pairwise_counts
from visloc.features.sift import descriptors_for_matching, extract_sift
from visloc.io.images import load_image, to_gray
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.io.layouts.sevenscenes import frames as seven_scenes_frames
from visloc.methods import configure


class FreeBlasExecutor(LocalExecutor):
    """The local executor without its BLAS limit, for comparison."""

    def map(self, fn, items):
        return self._pool.map(fn, items)


def main() -> None:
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


if __name__ == "__main__":
    main()
