"""The default pipeline at building scale: maps of ~1k, ~3k and ~10k images, the same ie-tower
queries against each — build throughput, query latency against its own feature extraction,
accuracy, and the resident memory of a process holding the map.

    cd bench && python building_scale.py [--every 10] [--sizes 1k,3k,10k] [--reuse] [--cold]
        [--passes 1] [--set K=V ...] [--features sift,orb-teblid]

Maps (CSV layout, absolute paths, default feature settings, SQLite under ../out/bench/scale):
10k = the ie-tower gallery + every 7-Scenes frame + both corridor passes + the loop + the 6,000
distractors; 3k = the ie-tower gallery + 627 distractors; 1k = every 3rd ie-tower gallery image
+ 209 distractors. Queries: every N-th ie-tower query (their level is the truth). Each map is
located from a fresh process through the Python API (features read on demand through the
default 256 MiB cache), so its RSS is what serving that map costs. With ``--passes N`` the
queries are located N times in that process and the last pass is reported: with a cache as
large as the map (``--set memory.matchable_cache_mb=...``), a query that misses nothing.
With ``--features``, each map is built with each local feature in turn (its own file), one
after the other in the same run; the map file's size is reported beside its RSS.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

from common import data_root, drop_page_cache, machine

OUT = Path(__file__).resolve().parents[1] / "out" / "bench" / "scale"

LOCATE = r"""
import json, sys, time
import numpy as np, psutil
import visloc.api as visloc
from pathlib import Path
from visloc.io.layouts import get_reader
from visloc.io.layouts.csv_index import CsvOptions

db, csv_path, every, passes = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
settings = sys.argv[5:]
queries = get_reader("csv").queries(csv_path.parent, CsvOptions(index=csv_path.name), None)
chosen = queries[::every]
with visloc.Map.open(db) as m:
    started = time.perf_counter()
    m.localizer(settings=settings)
    prepare_s = time.perf_counter() - started
    for _ in range(passes):
        total, extraction, right, confident_wrong, localized = [], [], 0, 0, 0
        stages = {}
        for q in chosen:
            t0 = time.perf_counter()
            a = m.locate(q.path, settings=settings)
            total.append((time.perf_counter() - t0) * 1000)
            extraction.append(a.timings.get("features_ms", 0.0))
            for stage, ms in a.timings.items():
                stages.setdefault(stage, []).append(ms)
            top = a.candidates[0].place if a.candidates else None
            right += top == q.truth_place
            localized += a.status == "localized"
            confident_wrong += a.status == "localized" and a.place != q.truth_place
    rss = psutil.Process().memory_info().rss / 2**20
    images = len(m.images)
print(json.dumps({"queries": len(chosen), "images": images, "prepare_s": prepare_s,
    "median_ms": float(np.median(total)), "p95_ms": float(np.percentile(total, 95)),
    "median_extraction_ms": float(np.median(extraction)),
    "ratio": float(np.median(np.array(total) / np.maximum(np.array(extraction), 1e-6))),
    "top1": right / len(chosen), "localized": localized / len(chosen),
    "confident_wrong": confident_wrong / len(chosen), "rss_mib": rss,
    "stage_medians_ms": {k: float(np.median(v)) for k, v in stages.items()}}))
"""


def image_rows(data: Path) -> dict[str, list[tuple[str, str, str]]]:
    """(absolute path, place, split) rows of every set, by set."""
    rows: dict[str, list[tuple[str, str, str]]] = {}
    with (data / "ie-tower" / "metadata.csv").open() as handle:
        ie = list(csv.DictReader(handle))
    root = data / "ie-tower"
    rows["ie_gallery"] = [
        (str(root / r["image"]), r["floor"], "map") for r in ie if r["split"] == "gallery"
    ]
    rows["ie_query"] = [
        (str(root / r["image"]), r["floor"], "query") for r in ie if r["split"] == "query"
    ]
    frames = sorted((data / "7scenes-redkitchen" / "frames").glob("*.color.jpg"))
    rows["kitchen"] = [(str(f), f"kitchen-{k // 50:02d}", "map") for k, f in enumerate(frames)]
    corridor = sorted((data / "corridor" / "ref").glob("*.jpg")) + sorted(
        (data / "corridor" / "query").glob("*.jpg")
    )
    rows["corridor"] = [(str(f), f"corridor-{k // 10:02d}", "map") for k, f in enumerate(corridor)]
    loop = sorted((data / "rtabmap-loop" / "samples").glob("*.jpg"))
    rows["loop"] = [(str(f), f"loop-{k // 10:02d}", "map") for k, f in enumerate(loop)]
    distractors = sorted((data / "distractors").glob("*.jpg"))
    rows["distractors"] = [
        (str(f), f"elsewhere-{k // 20:03d}", "map") for k, f in enumerate(distractors)
    ]
    return rows


def write_index(path: Path, rows: list[tuple[str, str, str]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["image", "place", "split"])
        writer.writerows(rows)


def build_scale_map(db: Path, index: Path, size: str, feature: str) -> tuple[float, int]:
    """Build one map from its CSV with a local feature; its seconds and kept images."""
    started = time.perf_counter()
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "visloc",
            "map",
            "build",
            str(OUT),
            "--layout",
            "csv",
            "--index",
            index.name,
            "--db",
            str(db),
            "--name",
            f"scale-{size}",
            "--replace",
            "--skip-bad",
            "--json",
            "--set",
            f"features.extractor={feature}",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    return time.perf_counter() - started, json.loads(build.stdout)["images"]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--every", type=int, default=10, help="Every N-th ie-tower query.")
    parser.add_argument("--sizes", default="1k,3k,10k")
    parser.add_argument(
        "--reuse", action="store_true", help="Locate against maps built before (no build)."
    )
    parser.add_argument(
        "--cold", action="store_true", help="Drop the map file from the page cache first."
    )
    parser.add_argument(
        "--passes", type=int, default=1, help="Locate the queries N times, report the last."
    )
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="A query option, K=V."
    )
    parser.add_argument(
        "--features", default="sift", help="Local features to build each map with, in turn."
    )
    args = parser.parse_args()
    rows = image_rows(data_root())
    maps = {
        "1k": rows["ie_gallery"][::3] + rows["distractors"][:209],
        "3k": rows["ie_gallery"] + rows["distractors"][:627],
        "10k": rows["ie_gallery"]
        + rows["kitchen"]
        + rows["corridor"]
        + rows["loop"]
        + rows["distractors"],
    }
    print(f"machine: {machine()}")
    columns = [
        "map", "feature", "images", "build s", "images/s", "prepare s", "median query ms",
        "p95 ms", "median extraction ms", "query / extraction", "top-1 level", "localized",
        "confident wrong", "RSS MiB", "map file MiB",
    ]  # fmt: skip
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    stage_medians: dict[str, dict[str, float]] = {}
    runs = [(s, f) for s in args.sizes.split(",") for f in args.features.split(",")]
    for size, feature in runs:
        index = OUT / f"map-{size}.csv"
        write_index(index, maps[size] + rows["ie_query"])
        # The default feature's maps keep their old names (--reuse finds them).
        db = OUT / (f"map-{size}.db" if feature == "sift" else f"map-{size}-{feature}.db")
        if args.reuse and db.is_file():
            seconds, images = float("nan"), None
        else:
            seconds, images = build_scale_map(db, index, size, feature)
        if args.cold:
            drop_page_cache(db)
        arguments = [str(db), str(index), str(args.every), str(args.passes), *args.overrides]
        run = subprocess.run(
            [sys.executable, "-c", LOCATE, *arguments],
            capture_output=True,
            text=True,
        )
        if run.returncode != 0:
            sys.exit(f"locating on the {size} map failed:\n{run.stderr.strip()}")
        r = json.loads(run.stdout.strip().splitlines()[-1])
        images = images or r["images"]
        cells = [
            size, feature, images, f"{seconds:.0f}", f"{images / seconds:.1f}",
            f"{r['prepare_s']:.1f}",
            f"{r['median_ms']:.0f}", f"{r['p95_ms']:.0f}", f"{r['median_extraction_ms']:.0f}",
            f"{r['ratio']:.2f}", f"{r['top1']:.3f}", f"{r['localized']:.3f}",
            f"{r['confident_wrong']:.3f}", f"{r['rss_mib']:.0f}",
            f"{db.stat().st_size / 2**20:.0f}",
        ]  # fmt: skip
        print("| " + " | ".join(str(c) for c in cells) + " |", flush=True)
        stage_medians[f"{size} {feature}"] = r["stage_medians_ms"]
    for size, medians in stage_medians.items():
        shown = ", ".join(f"{k.removesuffix('_ms')} {v:.0f}" for k, v in medians.items())
        print(f"{size} stage medians, ms: {shown}")


if __name__ == "__main__":
    main()
