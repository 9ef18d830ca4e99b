"""A build's feature extraction with glibc's default allocator thresholds against the fixed
ones visloc sets (`visloc.engine.heap`): images/s, CPU in user and kernel mode, page faults,
peak resident memory.

    cd bench && python heap.py [--images 300] [--rounds 3]

Each run is a fresh process (the thresholds are process-wide and set once) that extracts the
first N ie-tower gallery images on the default pool; the two variants alternate. Prints a
Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

from common import data_root, machine

RUN = r"""
import dataclasses, json, resource, sys, time
from pathlib import Path
import visloc.mapping.extract as extract
from visloc.config import FeatureSettings
from visloc.engine import LocalExecutor
from visloc.io.layouts import get_reader
from visloc.io.layouts.csv_index import CsvOptions
from visloc.mapping.build import extract_dataset

root, images, variant = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
if variant == "default":
    extract.retain_freed_memory = lambda: False
dataset = get_reader("csv").read(root, CsvOptions(index="metadata.csv", place_column="floor"))
dataset = dataclasses.replace(dataset, images=dataset.images[:images])
before = resource.getrusage(resource.RUSAGE_SELF)
started = time.perf_counter()
with LocalExecutor() as pool:
    kept, _ = extract_dataset(dataset, FeatureSettings(), pool, skip_bad_images=True)
seconds = time.perf_counter() - started
after = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({
    "images_per_s": len(kept) / seconds,
    "user_s": after.ru_utime - before.ru_utime,
    "system_s": after.ru_stime - before.ru_stime,
    "page_faults": after.ru_minflt - before.ru_minflt,
    "peak_rss_mib": after.ru_maxrss / 1024,
}))
"""

VARIANTS = {"default": "glibc's defaults", "retain": "visloc's (32 MiB mapping, 128 MiB trim)"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=300, help="ie-tower gallery images")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    root = data_root() / "ie-tower"
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in VARIANTS}
    for round_ in range(args.rounds):
        names = list(VARIANTS) if round_ % 2 == 0 else list(reversed(VARIANTS))
        for name in names:
            done = subprocess.run(
                [sys.executable, "-c", RUN, str(root), str(args.images), name],
                capture_output=True,
                text=True,
                check=True,
            )
            runs[name].append(json.loads(done.stdout.strip().splitlines()[-1]))
    print(f"machine: {machine()}; {args.images} ie-tower gallery images, {args.rounds} rounds\n")
    print(
        "| allocator thresholds | images/s (each round) | median | user s | kernel s "
        "| page faults | peak RSS MiB |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, label in VARIANTS.items():
        rows = runs[name]
        rates = [r["images_per_s"] for r in rows]

        def median(key: str, rows: list[dict[str, float]] = rows) -> float:
            return statistics.median(r[key] for r in rows)

        print(
            f"| {label} | {' / '.join(f'{v:.1f}' for v in rates)} | {statistics.median(rates):.1f}"
            f" | {median('user_s'):.1f} | {median('system_s'):.1f}"
            f" | {median('page_faults'):,.0f} | {median('peak_rss_mib'):.0f} |"
        )


if __name__ == "__main__":
    main()
