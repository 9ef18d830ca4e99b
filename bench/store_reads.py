"""Reading map images' features from a SQLite map file whose pages are not in the page cache:
the file as it is against a compacted copy (``MapStore.compact``, i.e. ``VACUUM``).

    cd bench && python store_reads.py [--db ../out/bench/scale/map-10k.db] [--images 100]

A map written over a replaced one (``map build --replace``) reuses the old map's freed pages
in free-list order, scattered over the file; a query's cache misses then read each image's
features from many places of the disk. The page cache is dropped for the file before every
round (``posix_fadvise(DONTNEED)``: no root needed); rounds alternate the two files.
"""

from __future__ import annotations

import argparse
import shutil
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np

from common import drop_page_cache, machine
from visloc.store import MapStore

OUT = Path(__file__).resolve().parents[1] / "out" / "bench" / "scale"


def cold_reads_ms(
    path: Path, image_ids: list[int], batches: int, images: int, seed: int
) -> list[float]:
    """Times of ``batches`` reads of ``images`` random images' features right after the file
    left the page cache (the store's own read, as a query's cache misses do it)."""
    rng = np.random.default_rng(seed)
    drop_page_cache(path)
    times = []
    with MapStore.open(str(path)) as store:
        for _ in range(batches):
            chosen = [int(i) for i in rng.choice(image_ids, images, replace=False)]
            started = time.perf_counter()
            store.read_features(chosen)
            times.append((time.perf_counter() - started) * 1000)
    return times


def pages(path: Path) -> tuple[int, int]:
    """The file's page count and free pages."""
    with sqlite3.connect(path) as conn:
        return (
            conn.execute("PRAGMA page_count").fetchone()[0],
            conn.execute("PRAGMA freelist_count").fetchone()[0],
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path, default=OUT / "map-10k.db")
    parser.add_argument("--images", type=int, default=100, help="images per read (a shortlist)")
    parser.add_argument("--batches", type=int, default=5, help="reads per round")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    if not args.db.is_file():
        raise SystemExit(f"no map file at {args.db}: run building_scale.py first")
    with tempfile.TemporaryDirectory(dir=args.db.parent) as scratch:
        compacted = Path(scratch) / "compacted.db"
        shutil.copyfile(args.db, compacted)
        started = time.perf_counter()
        with MapStore.open(str(compacted)) as store:
            if not store.compact():
                raise SystemExit(f"could not compact a copy of {args.db}")
        compact_s = time.perf_counter() - started
        with sqlite3.connect(args.db) as conn:
            image_ids = [r[0] for r in conn.execute("SELECT image_id FROM features")]
        files = {"as built": args.db, "compacted": compacted}
        times: dict[str, list[float]] = {name: [] for name in files}
        for round_ in range(args.rounds):
            order = list(files) if round_ % 2 == 0 else list(reversed(files))
            for name in order:
                times[name] += cold_reads_ms(
                    files[name], image_ids, args.batches, args.images, seed=round_
                )
        print(
            f"machine: {machine()}; {args.db.name}, {len(image_ids)} images; compacting a copy "
            f"took {compact_s:.1f} s\n"
        )
        print(
            f"| file | pages (free) | MiB | median ms to read {args.images} images, cold "
            "| first read of each round |"
        )
        print("|---|---|---|---|---|")
        for name, path in files.items():
            total, free = pages(path)
            first = [times[name][r * args.batches] for r in range(args.rounds)]
            print(
                f"| {name} | {total:,} ({free:,}) | {path.stat().st_size / 2**20:,.0f} | "
                f"{np.median(times[name]):.1f} | {' / '.join(f'{t:.0f}' for t in first)} |"
            )


if __name__ == "__main__":
    main()
