"""Soak test of ``visloc serve --workers 2`` on loopback: 64 clients for 10 minutes that
honour Retry-After (bench/soak_locustfile.py), the server's resident memory sampled every
10 s. Passes when no request failed but by 503-with-Retry-After, the answered requests' p99 is
at most 3x their p50, and the memory of the last minute is within 10 % of the second's.

    cd bench && python soak.py [--minutes 10] [--clients 64]

Uses the 7-Scenes kitchen map of bench/service_load.py (built once under ../out/bench/).
Prints the numbers for docs/benchmarks.md and exits 1 if a criterion fails.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

from common import data_root, machine
from service_load import OUT, build_map, free_port, query_folder, resident_mb, wait_for_health

HERE = Path(__file__).resolve().parent


def sample_memory(pid: int, every_s: float, stop: threading.Event, into: list) -> None:
    while not stop.wait(every_s):
        try:
            into.append((time.monotonic(), resident_mb(pid)))
        except Exception:  # the server is gone: the run will say so
            return


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--clients", type=int, default=64)
    args = parser.parse_args()
    scene = data_root() / "7scenes-redkitchen"
    db = OUT / "load-kitchen.db"
    build_map(scene, db)
    queries = query_folder(scene)
    port = free_port()
    # Every client comes from 127.0.0.1: the per-address connection cap (default 64) would
    # count them as one phone's 64 connections.
    command = [sys.executable, "-m", "visloc", "serve", "--port", str(port), "--workers", "2"]
    command += ["--max-connections-per-ip", str(args.clients + 32)]
    log = OUT / "soak-server.log"
    server = subprocess.Popen(
        command,
        stderr=log.open("w"),
        stdout=subprocess.DEVNULL,
        env={**os.environ, "VISLOC_DB": str(db)},
    )
    url = f"http://127.0.0.1:{port}"
    memory: list[tuple[float, float]] = []
    stop = threading.Event()
    try:
        wait_for_health(url)
        sampler = threading.Thread(target=sample_memory, args=(server.pid, 10.0, stop, memory))
        sampler.start()
        seconds = int(args.minutes * 60)
        prefix = OUT / "soak"
        locust = shutil.which("locust", path=str(Path(sys.executable).parent)) or "locust"
        run = [locust, "-f", str(HERE / "soak_locustfile.py"), "--headless", "--host", url]
        run += ["-u", str(args.clients), "-r", str(args.clients), "-t", f"{seconds}s"]
        run += ["--csv", str(prefix), "--only-summary", "--loglevel", "ERROR"]
        env = dict(os.environ, VISLOC_LOAD_QUERIES=str(queries))
        subprocess.run(run, env=env, check=False, capture_output=True, timeout=seconds + 300)
        health = httpx.get(f"{url}/health", timeout=5).json()
    finally:
        stop.set()
        server.terminate()
        server.wait(timeout=60)
    with open(f"{prefix}_stats.csv") as table:
        rows = {row["Name"]: row for row in csv.DictReader(table)}
    answered, refused = rows["/locate"], rows.get("/locate 503 retry-after")
    failures = sum(int(r["Failure Count"]) for name, r in rows.items() if name != "Aggregated")
    p50, p95, p99 = (float(answered[k]) for k in ("50%", "95%", "99%"))
    second = [mb for t, mb in memory if memory[0][0] + 60 <= t < memory[0][0] + 120]
    last = [mb for t, mb in memory if t >= memory[-1][0] - 60]
    growth = (max(last) - max(second)) / max(second)
    errors = sum("Traceback" in line for line in log.read_text().splitlines())
    print(f"machine: {machine()}")
    print(f"{args.clients} clients, {args.minutes:g} min, --workers 2")
    print(
        f"answered {answered['Request Count']} ({float(answered['Requests/s']):.2f}/s), "
        f"503 with Retry-After {refused['Request Count'] if refused else 0}, "
        f"other failures {failures}; p50 {p50:.0f} ms, p95 {p95:.0f} ms, p99 {p99:.0f} ms "
        f"(p99/p50 {p99 / p50:.2f})"
    )
    print(
        f"server RSS (front end + workers): second minute {max(second):.0f} MiB, last minute "
        f"{max(last):.0f} MiB ({growth:+.1%}); samples {[round(mb) for _, mb in memory]}"
    )
    print(f"pool: {health['pool']}; tracebacks in the server log: {errors}")
    ok = failures == 0 and p99 <= 3 * p50 and growth <= 0.10 and errors == 0
    print("PASS" if ok else "FAIL")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
