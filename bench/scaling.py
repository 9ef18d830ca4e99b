"""Build throughput and query latency against map size (100, 400, 800 7-Scenes images).

Run: python bench/scaling.py [--sizes 100,400,800] [--queries 5]
Prints a Markdown table for docs/benchmarks.md. Maps go to a temporary SQLite file.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from common import data_root, machine
from visloc.engine import LocalExecutor
from visloc.io.images import load_image
from visloc.io.layouts import read_dataset
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.build import build_map
from visloc.methods import configure
from visloc.store import MapStore


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", default="100,400,800")
    parser.add_argument("--queries", type=int, default=5)
    args = parser.parse_args()
    scene = data_root() / "7scenes-redkitchen"
    queries = [
        load_image(scene / "frames" / f"frame-{i:06d}.color.jpg")
        for i in np.linspace(3, 797, args.queries).astype(int)
    ]
    print(f"machine: {machine()}\n")
    print(
        "| map images | features | build s | images/s | method | matcher | median query ms "
        "| ms per map image |"
    )
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for size in (int(s) for s in args.sizes.split(",")):
            dataset = read_dataset("7scenes", scene, SevenScenesOptions(stride=800 // size))
            db = str(Path(tmp) / f"map{size}.db")
            with MapStore.open(db, create=True) as store, LocalExecutor() as executor:
                started = time.perf_counter()
                summary = build_map(dataset, store, executor, name="bench")
                build_s = time.perf_counter() - started
                map_data = store.load_map()
            for method in ("thesis-sift", "visloc"):
                for matcher in ("auto", "brute", "flann"):
                    localizer = configure(method, [f'matching.matcher="{matcher}"']).create()
                    localizer.prepare(map_data)
                    localizer.locate(queries[0])  # builds lazily made k-d trees
                    times = []
                    for query in queries:
                        started = time.perf_counter()
                        localizer.locate(query)
                        times.append((time.perf_counter() - started) * 1000.0)
                    localizer.close()
                    median = float(np.median(times))
                    print(
                        f"| {summary.images} | {summary.features:,} | {build_s:.1f} | "
                        f"{summary.images / build_s:.1f} | {method} | {matcher} | "
                        f"{median:.0f} | {median / summary.images:.2f} |",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
