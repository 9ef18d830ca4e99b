"""A build's feature extraction with glibc's default allocator thresholds against the fixed
ones visloc sets (`visloc.engine.heap`): images/s, CPU in user and kernel mode, page faults,
peak resident memory.

    cd bench && python heap.py [--images 300] [--rounds 3]

Each run is a fresh process (the thresholds are process-wide and set once) that extracts the
first N ie-tower gallery images on the default pool; the two variants alternate. Prints a
Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

from common import ie_tower_variant_runs, medians

RUN = r"""
import dataclasses, json, resource, sys, time
from pathlib import Path
import visloc.mapping.extract as extract
from visloc.features.options import FeatureSettings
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
    runs = ie_tower_variant_runs(__doc__, RUN, list(VARIANTS), 300, 3)
    print(
        "| allocator thresholds | images/s (each round) | median | user s | kernel s "
        "| page faults | peak RSS MiB |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, label in VARIANTS.items():
        rates = [r["images_per_s"] for r in runs[name]]
        median = medians(runs[name])
        print(
            f"| {label} | {' / '.join(f'{v:.1f}' for v in rates)} | {median['images_per_s']:.1f}"
            f" | {median['user_s']:.1f} | {median['system_s']:.1f}"
            f" | {median['page_faults']:,.0f} | {median['peak_rss_mib']:.0f} |"
        )


if __name__ == "__main__":
    main()
