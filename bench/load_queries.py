"""The held-out frames both locust clients post (bench/locustfile.py, bench/soak_locustfile.py):
read once from the folder ``$VISLOC_LOAD_QUERIES``, handed out in turn."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

_QUERIES = sorted(Path(os.environ["VISLOC_LOAD_QUERIES"]).glob("*.color.jpg"))
if not _QUERIES:
    raise SystemExit("VISLOC_LOAD_QUERIES names a folder without *.color.jpg frames")
_IMAGES = [path.read_bytes() for path in _QUERIES]
_NEXT = itertools.cycle(range(len(_IMAGES)))


def next_query() -> bytes:
    """The next frame's JPEG bytes."""
    return _IMAGES[next(_NEXT)]


def stream_frames() -> list[bytes]:
    """Every frame of the folder in name order (a camera stream for the session client)."""
    return list(_IMAGES)
