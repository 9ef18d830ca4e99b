"""The default pipeline on map shards in Ray actors (the paper's speed-up figure, on the
machine we have): query latency and throughput against map size for 1, 2 and 4 shards and
against concurrent clients, the Ray path's per-query overhead against the local executor on
the same map, the memory of each shard, and whether the answers are identical.

    cd bench && python shards.py [--every 12] [--sizes 1k,3k,10k] [--shards 1,2,4]

Uses the maps of building_scale.py (run it first: ../out/bench/scale/map-*.db). One local
Ray cluster is started here (as many logical CPUs as the machine has). The local baseline
holds every feature in memory (features="all"), as a shard does, so the difference between
the two is the transport alone: three rounds of actor calls per query (retrieval,
nearest-neighbour distances, verification) and their arguments through the object store.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import psutil
import ray

from common import machine, resident_mib
from visloc.io.images import load_image
from visloc.io.layouts import get_reader
from visloc.io.layouts.csv_index import CsvOptions
from visloc.methods import configure
from visloc.methods.placevote.ray_shards import connect, shard_status, stop_shards
from visloc.store import MapData, MapStore

SCALE = Path(__file__).resolve().parents[1] / "out" / "bench" / "scale"
OUT = Path(__file__).resolve().parents[1] / "out" / "bench" / "shards"


def scale_map(size: str, every: int) -> tuple[list[np.ndarray], MapData, MapData]:
    """A building-scale map's ie-tower queries (every N-th, decoded), the map with every
    feature in memory (the local baseline, as a shard holds them) and its metadata alone (what
    a front end loads)."""
    db, index = SCALE / f"map-{size}.db", SCALE / f"map-{size}.csv"
    if not db.is_file():
        raise SystemExit(f"no {db}: run building_scale.py first")
    queries = get_reader("csv").queries(SCALE, CsvOptions(index=index.name), None)
    images = [load_image(q.path) for q in queries[::every]]
    with MapStore.open(str(db)) as store:
        whole = store.load_map(features="all")
        front = store.load_map(features="none", artefacts=False)
    return images, whole, front


def answers(localizer, images: list[np.ndarray]) -> tuple[list[dict], list[float]]:
    """Every query's answer (without timings) and its latency in ms, one after another."""
    out, latency = [], []
    for rgb in images:
        started = time.perf_counter()
        answer = localizer.locate(rgb).to_dict()
        latency.append((time.perf_counter() - started) * 1000)
        answer.pop("timings")
        out.append(answer)
    return out, latency


def throughput(localizer, images: list[np.ndarray], clients: int) -> float:
    """Queries a second with ``clients`` callers at once."""
    started = time.perf_counter()
    with ThreadPoolExecutor(clients) as pool:
        list(pool.map(localizer.locate, images))
    return len(images) / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--every", type=int, default=12, help="Every N-th ie-tower query.")
    parser.add_argument("--sizes", default="1k,3k,10k")
    parser.add_argument("--shards", default="1,2,4")
    parser.add_argument("--clients", default="1,2,4")
    args = parser.parse_args()
    shard_counts = [int(s) for s in args.shards.split(",")]
    client_counts = [int(c) for c in args.clients.split(",")]
    connect("", num_cpus=psutil.cpu_count())
    print(f"machine: {machine()}")
    rows = []
    for size in args.sizes.split(","):
        images, whole, front = scale_map(size, args.every)
        local = configure("visloc").create()
        local.prepare(whole)
        answers(local, images[:3])  # warm caches and BLAS
        expected, local_ms = answers(local, images)
        base = {
            "map": size,
            "images": len(whole.images),
            "queries": len(images),
            "local_median_ms": float(np.median(local_ms)),
            "local_qps": {c: throughput(local, images, c) for c in client_counts},
        }
        del whole, local
        for count in shard_counts:
            started = time.perf_counter()
            sharded = configure(
                "visloc", ["executor.kind=ray", f"shards.count={count}", "shards.timeout_s=900"]
            ).create()
            sharded.prepare(front)
            attach_s = time.perf_counter() - started
            answers(sharded, images[:3])
            got, ray_ms = answers(sharded, images)
            overhead = np.array(ray_ms) - np.array(local_ms)
            qps = {c: throughput(sharded, images, c) for c in client_counts}
            stats = shard_status("", front.info.name)
            stats = [s for s in stats if s["name"].endswith(f"/{count}")]
            row = {
                **base,
                "shards": count,
                "attach_s": attach_s,
                "median_ms": float(np.median(ray_ms)),
                "p95_ms": float(np.percentile(ray_ms, 95)),
                "overhead_median_ms": float(np.median(overhead)),
                "identical": sum(a == b for a, b in zip(got, expected, strict=True)),
                "qps": qps,
                "shard_rss_mib": [s["rss_bytes"] / 2**20 for s in stats],
                "shard_feature_mib": [s["feature_bytes"] / 2**20 for s in stats],
                "front_end_rss_mib": resident_mib(),
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
            sharded.close()
            stop_shards("", front.info.name)
            time.sleep(2)  # let the killed actors' memory go before the next count
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "shards.json").write_text(json.dumps(rows, indent=1))
    print_table(rows, client_counts)
    ray.shutdown()


def print_table(rows: list[dict], clients: list[int]) -> None:
    """The markdown table of docs/benchmarks.md."""
    head = ["map", "shards", "attach s", "local median ms", "sharded median ms", "p95 ms",
            "overhead ms (median per query)", "identical answers"]  # fmt: skip
    head += [f"q/s local / sharded, {c} client{'s' * (c > 1)}" for c in clients]
    head += ["RSS per shard MiB", "features per shard MiB"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        cells = [
            f"{r['map']} ({r['images']})",
            str(r["shards"]),
            f"{r['attach_s']:.0f}",
            f"{r['local_median_ms']:.0f}",
            f"{r['median_ms']:.0f}",
            f"{r['p95_ms']:.0f}",
            f"{r['overhead_median_ms']:+.1f}",
            f"{r['identical']}/{r['queries']}",
        ]
        cells += [f"{r['local_qps'][c]:.2f} / {r['qps'][c]:.2f}" for c in clients]
        cells += [
            " ".join(f"{v:.0f}" for v in r["shard_rss_mib"]),
            " ".join(f"{v:.0f}" for v in r["shard_feature_mib"]),
        ]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
