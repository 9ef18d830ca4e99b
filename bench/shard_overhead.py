"""Where one Ray shard's per-query overhead goes: the same queries, warm, against the local
executor, then one shard, then the local executor again (interleaved, so the machine's drift
shows as the difference between the two local runs), with the median of every stage.

    cd bench && python shard_overhead.py [--size 1k] [--every 24] [--passes 2]

Uses a map of building_scale.py (../out/bench/scale/map-SIZE.db) and a local Ray cluster.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import psutil

from common import machine
from shards import scale_map
from visloc.methods import configure
from visloc.methods.placevote.ray_shards import connect, stop_shards


def stage_medians(localizer, images: list[np.ndarray], passes: int) -> dict[str, float]:
    """Median ms of each stage and of the whole query, after three warm-up queries."""
    for rgb in images[:3]:
        localizer.locate(rgb)
    stages: dict[str, list[float]] = {}
    for _ in range(passes):
        for rgb in images:
            started = time.perf_counter()
            answer = localizer.locate(rgb)
            total = (time.perf_counter() - started) * 1000
            for stage, ms in {**answer.timings, "total_ms": total}.items():
                stages.setdefault(stage, []).append(ms)
    return {stage: float(np.median(ms)) for stage, ms in stages.items()}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", default="1k")
    parser.add_argument("--every", type=int, default=24, help="Every N-th ie-tower query.")
    parser.add_argument("--passes", type=int, default=2)
    args = parser.parse_args()
    images, whole, front = scale_map(args.size, args.every)
    connect("", num_cpus=psutil.cpu_count())
    print(f"machine: {machine()}")
    local = configure("visloc").create()
    local.prepare(whole)
    sharded = configure(
        "visloc", ["executor.kind=ray", "shards.count=1", "shards.timeout_s=900"]
    ).create()
    sharded.prepare(front)
    runs = {
        "local": stage_medians(local, images, args.passes),
        "1 shard": stage_medians(sharded, images, args.passes),
        "local again": stage_medians(local, images, args.passes),
    }
    stages = list(runs["local"])
    print(f"{len(images)} queries x {args.passes} passes, map {args.size}")
    print("| run | " + " | ".join(s.removesuffix("_ms") for s in stages) + " |")
    print("|---|" + "---|" * len(stages))
    for name, medians in runs.items():
        print(f"| {name} | " + " | ".join(f"{medians.get(s, 0.0):.1f}" for s in stages) + " |")
    sharded.close()
    stop_shards("", front.info.name)


if __name__ == "__main__":
    main()
