"""Load test of tracking sessions on ``visloc serve``: N phones, each a session sending a
camera stream at R frames a second, for S seconds; throughput, p50/p95 of a frame, failures,
the tracked statuses, and the server's resident memory.

    cd bench && python session_load.py [--sessions 4] [--rate 2] [--seconds 60] [--workers 2]
        [--flood 8]

``--flood N``: N more clients send single images to ``/locate`` as fast as they are answered
(bench/service_load.py's clients) for the same seconds: are the streams still served?

The map is bench/service_load.py's kitchen (every 8th of the first 400 frames); the stream
is the second pass, every 4th frame of 400-799, in order.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from common import data_root, machine
from service_load import OUT, build_map, free_port, query_folder, resident_mb, wait_for_health

HERE = Path(__file__).resolve().parent


def stream_folder(scene: Path) -> Path:
    """The second pass, every 4th frame, as links in a folder (name order is time order)."""
    folder = Path(tempfile.mkdtemp(prefix="visloc-stream-"))
    for frame in sorted((scene / "frames").glob("*.color.jpg"))[400:800:4]:
        (folder / frame.name).symlink_to(frame)
    return folder


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sessions", type=int, default=4)
    parser.add_argument("--rate", type=float, default=2.0)
    parser.add_argument("--seconds", type=int, default=60)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--flood", type=int, default=0, help="/locate clients beside them.")
    args = parser.parse_args()
    scene = data_root() / "7scenes-redkitchen"
    db = OUT / "load-kitchen.db"
    build_map(scene, db)
    frames = stream_folder(scene)
    port = free_port()
    command = [sys.executable, "-m", "visloc", "serve", "--db", str(db), "--port", str(port)]
    command += ["--workers", str(args.workers), "--queue", "64"]
    server = subprocess.Popen(command, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    prefix = OUT / "sessions"
    try:
        wait_for_health(url)
        env = dict(os.environ, VISLOC_LOAD_QUERIES=str(frames), VISLOC_FRAME_RATE=str(args.rate))
        locust = shutil.which("locust", path=str(Path(sys.executable).parent)) or "locust"
        run = [locust, "-f", str(HERE / "session_locustfile.py"), "--headless", "--host", url]
        run += ["-u", str(args.sessions), "-r", str(args.sessions), "-t", f"{args.seconds}s"]
        run += ["--csv", str(prefix), "--only-summary", "--loglevel", "ERROR"]
        flood = None
        if args.flood:
            flood_env = dict(os.environ, VISLOC_LOAD_QUERIES=str(query_folder(scene)))
            flooding = [locust, "-f", str(HERE / "locustfile.py"), "--headless", "--host", url]
            flooding += ["-u", str(args.flood), "-r", str(args.flood), "-t", f"{args.seconds}s"]
            flooding += ["--csv", str(OUT / "flood"), "--only-summary", "--loglevel", "ERROR"]
            flood = subprocess.Popen(
                flooding, env=flood_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
        subprocess.run(run, env=env, check=False, capture_output=True, timeout=args.seconds + 120)
        if flood is not None:
            flood.wait(timeout=120)
        memory = resident_mb(server.pid)
    finally:
        server.terminate()
        server.wait(timeout=60)
    with open(f"{prefix}_stats.csv") as table:
        rows = {row["Name"]: row for row in csv.DictReader(table)}
    frame = rows["/sessions/{id}/frames"]
    statuses = {
        name: int(row["Request Count"]) for name, row in rows.items() if row.get("Type") == "STATUS"
    }
    print(f"machine: {machine()}")
    print(
        "| workers | sessions | frames/s each | seconds | frames | frames/s | p50 ms | p95 ms "
        "| p99 ms | failures | statuses | server RSS MiB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    print(
        f"| {args.workers} | {args.sessions} | {args.rate:g} | {args.seconds} | "
        f"{frame['Request Count']} | {float(frame['Requests/s']):.2f} | {float(frame['50%']):.0f} "
        f"| {float(frame['95%']):.0f} | {float(frame['99%']):.0f} | {frame['Failure Count']} | "
        f"{', '.join(f'{k} {v}' for k, v in sorted(statuses.items()))} | {memory:.0f} |"
    )
    if args.flood:
        with open(OUT / "flood_stats.csv") as table:
            locate = {row["Name"]: row for row in csv.DictReader(table)}["/locate"]
        answered = int(frame["Request Count"]) - int(frame["Failure Count"])
        print(
            f"\nbeside {args.flood} clients flooding /locate ({locate['Request Count']} "
            f"requests, {locate['Failure Count']} refused or failed): the sessions' frames "
            f"answered {answered}/{frame['Request Count']}"
        )


if __name__ == "__main__":
    main()
