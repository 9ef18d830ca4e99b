"""A map build against the extraction of its own images, for each local feature: the
extraction alone (``extract_dataset`` on the executor a build uses, one thread per CPU), then
the whole build (extraction, places, the default's index, the writes) of the same images into
a fresh SQLite file, one feature after the other in one run.

    cd bench && python build_rate.py [--every 3]

Images: every N-th ie-tower gallery image (phone video frames, 640x360) and every N-th
7-Scenes kitchen frame (640x480, with depth and poses: 3-D points). Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import csv
import tempfile
import time
from pathlib import Path

from common import data_root, machine
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.io.layouts.csv_index import CsvOptions
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.build import BuildOptions, ExtractorChoice, build_map, extract_dataset
from visloc.store import MapStore


def _datasets(every: int, scratch: Path) -> dict[str, object]:
    data = data_root()
    with (data / "ie-tower" / "metadata.csv").open() as handle:
        gallery = [r for r in csv.DictReader(handle) if r["split"] == "gallery"][::every]
    index = scratch / "ie.csv"
    with index.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["image", "place"])
        writer.writerows((str(data / "ie-tower" / r["image"]), r["floor"]) for r in gallery)
    return {
        "ie-tower gallery": read_dataset("csv", scratch, CsvOptions(index=index.name)),
        "7-Scenes kitchen": read_dataset(
            "7scenes", data / "7scenes-redkitchen", SevenScenesOptions(stride=every)
        ),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--every", type=int, default=3, help="Every N-th image of each set.")
    args = parser.parse_args()
    print(f"machine: {machine()}\n")
    print(
        "| set | feature | images | extraction only s | images/s | build s | images/s "
        "| build rate / extraction rate |"
    )
    print("|" + " --- |" * 8)
    with tempfile.TemporaryDirectory() as scratch:
        for name, dataset in _datasets(args.every, Path(scratch)).items():
            for feature in ("sift", "orb-teblid"):
                options = BuildOptions(features=ExtractorChoice(feature))
                with LocalExecutor(0) as executor:
                    started = time.perf_counter()
                    kept, _ = extract_dataset(dataset, options.feature_settings, executor)
                    extraction = time.perf_counter() - started
                    del kept
                    db = Path(scratch) / f"{feature}-{len(dataset.images)}.db"
                    started = time.perf_counter()
                    with MapStore.open(str(db), create=True) as store:
                        build_map(dataset, store, executor, name="rate", options=options)
                    build = time.perf_counter() - started
                n = len(dataset.images)
                print(
                    f"| {name} | {feature} | {n} | {extraction:.1f} | {n / extraction:.1f} "
                    f"| {build:.1f} | {n / build:.1f} | {extraction / build:.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
