"""The service's wire under the faults of issue 39, on loopback: /health on a kept-alive
connection against a new connection each time, and /health while the whole connection cap is
held by idle sockets from other addresses; the server's resident memory beside. With
``--compare SRC`` the same run against another checkout's ``src`` (the code before), server
by server in one run.

    cd bench && python wire_faults.py [--compare /path/to/old/src] [--requests 200]

Builds the corridor's first pass as a map (SQLite) once under ../out/bench/. Prints a
Markdown table (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

from common import data_root, machine
from service_load import OUT, free_port, resident_mb, wait_for_health

SRC = Path(__file__).resolve().parents[1] / "src"


def build_map(db: Path) -> None:
    if db.exists():
        return
    db.parent.mkdir(parents=True, exist_ok=True)
    ref = data_root() / "corridor" / "ref"
    command = [sys.executable, "-m", "visloc", "map", "build", str(ref), "--layout", "sequence"]
    subprocess.run([*command, "--db", str(db), "--name", "corridor"], check=True)


REQUEST = b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"


def _response(sock: socket.socket) -> bytes:
    """One whole response (headers, then the body its Content-Length gives)."""
    data = b""
    while b"\r\n\r\n" not in data:
        data += sock.recv(65536)
    head, _, body = data.partition(b"\r\n\r\n")
    length = int(
        next(
            line for line in head.lower().split(b"\r\n") if line.startswith(b"content-length")
        ).split(b":")[1]
    )
    while len(body) < length:
        body += sock.recv(65536)
    assert head.startswith(b"HTTP/1.1 200"), head
    return body


def health_ms(port: int, requests: int, keep_alive: bool) -> list[float]:
    """Each /health request's time over raw sockets (no client library's own setup in it): on
    one kept-alive connection, or a new connection each (its connect included)."""
    times = []
    kept = socket.create_connection(("127.0.0.1", port)) if keep_alive else None
    try:
        for _ in range(requests + 1):
            started = time.perf_counter()
            sock = kept or socket.create_connection(("127.0.0.1", port))
            sock.sendall(REQUEST)
            _response(sock)
            if kept is None:
                sock.close()
            times.append((time.perf_counter() - started) * 1000.0)
    finally:
        if kept is not None:
            kept.close()
    return times[1:]  # the first warms the connection


def held_idle(port: int, count: int, per_address: int) -> list[socket.socket]:
    """``count`` connections that send nothing, ``per_address`` from each loopback address."""
    held = []
    for k in range(count):
        sock = socket.socket()
        sock.bind((f"127.0.{k // per_address // 250}.{k // per_address % 250 + 2}", 0))
        sock.settimeout(5)
        sock.connect(("127.0.0.1", port))
        held.append(sock)
    return held


def measure(src: Path, db: Path, requests: int) -> dict[str, float | str]:
    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(src))
    command = [sys.executable, "-m", "visloc", "serve", "--db", str(db), "--port", str(port)]
    server = subprocess.Popen([*command, "--workers", "1"], env=env, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}/health"
    try:
        wait_for_health(url.removesuffix("/health"))
        fresh = health_ms(port, requests, keep_alive=False)
        kept = health_ms(port, requests, keep_alive=True)
        held = held_idle(port, 512, 60)
        try:
            started = time.perf_counter()
            try:
                status = str(httpx.get(url, timeout=5).status_code)
            except httpx.HTTPError as exc:
                status = type(exc).__name__
            under_idle = (time.perf_counter() - started) * 1000.0
        finally:
            for sock in held:
                sock.close()
        return {
            "new p50": float(np.median(fresh)),
            "kept p50": float(np.median(kept)),
            "kept p95": float(np.percentile(kept, 95)),
            "idle status": status,
            "idle ms": under_idle,
            "rss": resident_mb(server.pid),
        }
    finally:
        server.terminate()
        server.wait(30)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--compare", type=Path, help="Another checkout's src folder.")
    parser.add_argument("--requests", type=int, default=200)
    args = parser.parse_args()
    db = OUT / "wire-corridor.db"
    build_map(db)
    print(f"machine: {machine()}")
    print(
        "| code | /health new connection p50 ms | kept-alive p50 ms | kept-alive p95 ms "
        "| /health with 512 idle sockets held | its ms | server RSS MiB |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    runs = [("this", SRC)] + ([("compared", args.compare)] if args.compare else [])
    for name, src in runs:
        row = measure(src, db, args.requests)
        print(
            f"| {name} | {row['new p50']:.2f} | {row['kept p50']:.2f} | {row['kept p95']:.2f} "
            f"| {row['idle status']} | {row['idle ms']:.0f} | {row['rss']:.0f} |"
        )


if __name__ == "__main__":
    main()
