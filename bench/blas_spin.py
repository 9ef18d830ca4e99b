"""A query's SIFT pass right after a matrix product, with NumPy's BLAS as it starts and held
to one thread (`visloc.engine.threads`): wall time and the process's CPU time per pass.

    cd bench && python blas_spin.py [--images 40] [--rounds 3]

OpenBLAS's worker threads spin for a while after each product; on a two-core machine the
spinning one takes a core from OpenCV's SIFT threads. Each run is a fresh process (the limit
is process-wide) that describes every 10th of the first 10 x N ie-tower gallery images,
decoded beforehand, once alone and once each right after a (900 x 128) by (128 x 1,000)
product — the size of a query's verification — alternating; the two variants alternate
between processes. Prints a Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

from common import ie_tower_variant_runs, medians

RUN = r"""
import json, sys, time
from pathlib import Path
import cv2
import numpy as np
from visloc.features.options import SiftOptions
from visloc.engine.threads import single_thread_blas
from visloc.features.sift import extract_sift

root, count, variant = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
if variant == "single":
    single_thread_blas()
paths = sorted(root.rglob("*.jpg"))[: 10 * count : 10]
images = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]
options = SiftOptions()
query = np.random.default_rng(0).random((900, 128), dtype=np.float32)
image = np.random.default_rng(1).random((1000, 128), dtype=np.float32)

def passes(after_product):
    wall = cpu = 0.0
    for gray in images:
        if after_product:
            query @ image.T
        started, cpu_started = time.perf_counter(), time.process_time()
        extract_sift(gray, options)
        wall += time.perf_counter() - started
        cpu += time.process_time() - cpu_started
    return 1000 * wall / len(images), 1000 * cpu / len(images)

passes(False)
time.sleep(0.5)
result = {}
for after_product in (False, True, False, True):
    wall, cpu = passes(after_product)
    key = "after" if after_product else "alone"
    result.setdefault(key + "_wall", []).append(wall)
    result.setdefault(key + "_cpu", []).append(cpu)
print(json.dumps({k: min(v) for k, v in result.items()}))
"""

VARIANTS = {"default": "as it starts (two threads)", "single": "one thread"}


def main() -> None:
    runs = ie_tower_variant_runs(__doc__, RUN, list(VARIANTS), 40, 3)
    print(
        "| NumPy's BLAS | SIFT alone ms | its CPU ms | SIFT after a product ms | its CPU ms "
        "| after / alone |"
    )
    print("|---|---|---|---|---|---|")
    for name, label in VARIANTS.items():
        median = medians(runs[name])
        print(
            f"| {label} | {median['alone_wall']:.1f} | {median['alone_cpu']:.1f}"
            f" | {median['after_wall']:.1f} | {median['after_cpu']:.1f}"
            f" | {median['after_wall'] / median['alone_wall']:.2f} |"
        )


if __name__ == "__main__":
    main()
