"""Load test of ``visloc serve`` on loopback: throughput and p50/p95/p99 for 1, 8 and 32
clients, with 1 and with 2 worker processes, and the resident memory of the server.

    cd bench && python service_load.py [--seconds 15]

Builds a 7-Scenes kitchen map (every 8th of the first 400 frames, SQLite, the default method)
once under ../out/bench/, then for each worker count starts the real server and runs locust
headless against it. Prints a Markdown table (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import psutil

from common import data_root, machine

HERE = Path(__file__).resolve().parent
OUT = HERE.parent / "out" / "bench"


def build_map(scene: Path, db: Path) -> None:
    if db.exists():
        return
    db.parent.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-m", "visloc", "map", "build", str(scene), "--layout", "7scenes"]
    command += ["--stride", "8", "--until", "400", "--db", str(db), "--name", "kitchen"]
    subprocess.run(command, check=True)


def query_folder(scene: Path) -> Path:
    """16 held-out frames (offset 4 from the map's, after frame 400) in a folder of links."""
    folder = Path(tempfile.mkdtemp(prefix="visloc-load-"))
    frames = sorted((scene / "frames").glob("*.color.jpg"))[404:1000:37][:16]
    for frame in frames:
        (folder / frame.name).symlink_to(frame)
    return folder


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def resident_mb(pid: int) -> float:
    """Resident memory of the server and its workers."""
    process = psutil.Process(pid)
    total = process.memory_info().rss
    for child in process.children(recursive=True):
        with contextlib.suppress(psutil.NoSuchProcess):
            total += child.memory_info().rss
    return total / 2**20


def wait_for_health(url: str, attempts: int = 600) -> None:
    """Until the server answers /health (its workers have loaded the map)."""
    for _ in range(attempts):
        try:
            if httpx.get(f"{url}/health", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            time.sleep(0.5)


def run_clients(url: str, users: int, seconds: int, queries: Path, prefix: Path) -> dict:
    env = dict(os.environ, VISLOC_LOAD_QUERIES=str(queries))
    locust = shutil.which("locust", path=str(Path(sys.executable).parent)) or "locust"
    command = [locust, "-f", str(HERE / "locustfile.py"), "--headless", "--host", url]
    command += ["-u", str(users), "-r", str(users), "-t", f"{seconds}s", "--csv", str(prefix)]
    command += ["--only-summary", "--loglevel", "ERROR"]
    subprocess.run(command, env=env, check=False, capture_output=True, timeout=seconds + 120)
    with open(f"{prefix}_stats.csv") as table:
        rows = {row["Name"]: row for row in csv.DictReader(table)}
    locate, health = rows["/locate"], rows["/health"]
    return {
        "rps": float(locate["Requests/s"]),
        "p50": float(locate["50%"]),
        "p95": float(locate["95%"]),
        "p99": float(locate["99%"]),
        "requests": int(locate["Request Count"]),
        "failures": int(locate["Failure Count"]),
        "health_p95": float(health["95%"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=int, default=15)
    args = parser.parse_args()
    scene = data_root() / "7scenes-redkitchen"
    db = OUT / "load-kitchen.db"
    build_map(scene, db)
    queries = query_folder(scene)
    print(f"machine: {machine()}")
    print(
        "| workers | clients | /locate req/s | p50 ms | p95 ms | p99 ms | requests | 503s/failures "
        "| /health p95 ms | server RSS MiB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for workers in (1, 2):
        port = free_port()
        server = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "visloc",
                "serve",
                "--db",
                str(db),
                "--port",
                str(port),
                "--workers",
                str(workers),
                "--queue",
                "64",
            ],
            stderr=subprocess.DEVNULL,
        )
        url = f"http://127.0.0.1:{port}"
        try:
            wait_for_health(url)
            for users in (1, 8, 32):
                stats = run_clients(
                    url, users, args.seconds, queries, OUT / f"load-{workers}-{users}"
                )
                print(
                    f"| {workers} | {users} | {stats['rps']:.2f} | {stats['p50']:.0f} | "
                    f"{stats['p95']:.0f} | {stats['p99']:.0f} | {stats['requests']} | "
                    f"{stats['failures']} | {stats['health_p95']:.0f} | "
                    f"{resident_mb(server.pid):.0f} |",
                    flush=True,
                )
        finally:
            server.terminate()
            server.wait(timeout=60)


if __name__ == "__main__":
    main()
