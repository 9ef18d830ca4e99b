"""Shared helpers of the benchmark scripts: data location, machine description, timing."""

from __future__ import annotations

import os
import platform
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
