"""A real visloc server (``python -m visloc serve`` in a subprocess) for the service tests."""

from __future__ import annotations

import contextlib
import os
import socket
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from tests.synthetic import write_places
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.mapping.build import BuildOptions, ExtractorChoice, build_map
from visloc.store import MapStore


def free_port() -> int:
    """A TCP port nobody listens on (now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    url: str
    port: int
    process: subprocess.Popen
    log: Path

    def log_lines(self) -> list[str]:
        """What the server wrote on stderr so far (the JSON access log among it)."""
        return self.log.read_text().splitlines()


@contextlib.contextmanager
def running_server(
    db: Path | str | None,
    *options: str,
    log: Path,
    env: dict[str, str] | None = None,
    scheme: str = "http",
    verify: ssl.SSLContext | bool = True,
) -> Iterator[Server]:
    """Start ``visloc serve`` on a free port and wait for /health; stop it afterwards. With
    ``db`` None the server finds its database in ``env`` ($VISLOC_DB); with ``scheme``
    https, ``verify`` holds the certificate authority to trust."""
    port = free_port()
    where = [] if db is None else ["--db", str(db)]
    with log.open("w") as stderr:
        process = subprocess.Popen(
            [sys.executable, "-m", "visloc", "serve", *where, "--port", str(port), *options],
            stderr=stderr,
            stdout=subprocess.DEVNULL,
            env=None if env is None else {**os.environ, **env},
        )
    url = f"{scheme}://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while True:
        try:
            if httpx.get(f"{url}/health", timeout=1, verify=verify).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            pytest.fail(f"server did not start: {log.read_text()[-2000:]}")
        time.sleep(0.2)
    try:
        yield Server(url, port, process, log)
    finally:
        process.terminate()
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()


def build_rooms(
    root: Path, name: str = "rooms", db: str | None = None, extractor: str = "sift"
) -> Path:
    """Three generated places of three views each, as a map of ``extractor`` features in a
    SQLite file (or in the database ``db`` names)."""
    write_places(root / "data", n_places=3, views=3)
    target = root / "map.db" if db is None else db
    options = BuildOptions(features=ExtractorChoice(extractor))
    with MapStore.open(str(target), create=True) as store, LocalExecutor() as executor:
        dataset = read_dataset("folders", root / "data")
        build_map(dataset, store, executor, name=name, options=options)
    return target
