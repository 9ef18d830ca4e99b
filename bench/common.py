"""Shared helpers of the benchmark scripts: data location, machine description, timing."""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


def data_root() -> Path:
    """$VISLOC_DATA, default ../shared/data relative to the repository root."""
    here = Path(__file__).resolve().parents[1]
    root = Path(os.environ.get("VISLOC_DATA", here.parent / "shared" / "data"))
    if not (root / "7scenes-redkitchen").is_dir():
        raise SystemExit(f"benchmark data not found at {root}: set VISLOC_DATA")
    return root


def image_sets(every: int) -> dict[str, list[Path]]:
    """Every ``every``-th image of each shared set (query sets more densely), by set."""
    data = data_root()
    with (data / "ie-tower" / "metadata.csv").open() as handle:
        ie = [
            data / "ie-tower" / r["image"] for r in csv.DictReader(handle) if r["split"] == "query"
        ]
    return {
        "ie-tower queries": ie[:: max(1, every // 2)],
        "ie-tower gallery": sorted((data / "ie-tower").glob("*/*.jpg"))[::every],
        "corridor": sorted((data / "corridor" / "query").glob("*.jpg"))[:: max(1, every // 6)],
        "7-Scenes": sorted((data / "7scenes-redkitchen" / "frames").glob("*.color.jpg"))[
            :: every * 2
        ],
        "distractors": sorted((data / "distractors").glob("*.jpg"))[:: every * 8],
        "loop": sorted((data / "rtabmap-loop" / "samples").glob("*.jpg"))[:: max(1, every // 2)],
    }


def machine() -> str:
    """One line naming the machine the numbers come from."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def resident_mib() -> float:
    """This process's resident memory now, in MiB."""
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of fn in milliseconds over repeats (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1000.0)
    return float(np.median(times))


def drop_page_cache(path: Path) -> None:
    """Ask the kernel to forget a file's cached pages (and its SQLite write-ahead log's), so the
    next reads come from the disk: ``posix_fadvise(DONTNEED)``, no root needed."""
    for part in (path, path.with_name(path.name + "-wal")):
        if part.exists():
            fd = os.open(part, os.O_RDONLY)
            try:
                os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
            finally:
                os.close(fd)


def alternating_runs(
    script: str, args: list[str], variants: list[str], rounds: int
) -> dict[str, list[dict[str, float]]]:
    """Each variant's results over ``rounds``: ``script`` run in a fresh process per variant
    and round (``python -c script *args variant``, its last line of output a JSON object),
    the variants' order reversed every other round so that a machine's drift is shared."""
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in variants}
    for round_ in range(rounds):
        for name in variants if round_ % 2 == 0 else list(reversed(variants)):
            done = subprocess.run(
                [sys.executable, "-c", script, *args, name],
                capture_output=True,
                text=True,
                check=True,
            )
            runs[name].append(json.loads(done.stdout.strip().splitlines()[-1]))
    return runs


def ie_tower_variant_runs(
    doc: str, script: str, variants: list[str], images: int, rounds: int
) -> dict[str, list[dict[str, float]]]:
    """The runs of a script that compares ``variants`` on the first ``--images`` ie-tower
    gallery images (its command line: ``--images``, ``--rounds`` of :func:`alternating_runs`;
    ``script`` is given the data folder and the image count); prints the machine line first."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--images", type=int, default=images, help="ie-tower gallery images")
    parser.add_argument("--rounds", type=int, default=rounds)
    args = parser.parse_args()
    root = data_root() / "ie-tower"
    runs = alternating_runs(script, [str(root), str(args.images)], variants, args.rounds)
    print(f"machine: {machine()}; {args.images} ie-tower gallery images, {args.rounds} rounds\n")
    return runs


def medians(rows: list[dict[str, float]]) -> dict[str, float]:
    """Each key's median over a variant's runs."""
    return {key: float(np.median([row[key] for row in rows])) for key in rows[0]}
