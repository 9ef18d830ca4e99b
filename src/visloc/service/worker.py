"""A localization worker process: ``python -m visloc.service.worker --db DB ...``.

The HTTP front end holds no map arrays; it hands each query to one of several such workers
over the worker's standard input and output, in length-prefixed frames (no pickling: a JSON
header, then the raw image bytes; the answer is one JSON frame). A worker prepares each
method's localizer once, answers one query at a time, and is killed and replaced by the front
end when a query runs past its deadline or the worker exceeds its memory limit.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import sys
from typing import Any, BinaryIO

from visloc.config import DB_ENVIRONMENT

#: Frames larger than this are refused (the front end limits uploads well below it).
MAX_FRAME = 256 * 1024 * 1024
#: The length prefix of every frame (both directions).
FRAME_LENGTH = struct.Struct("<Q")


def write_frame(stream: BinaryIO, payload: bytes) -> None:
    """One length-prefixed frame."""
    stream.write(FRAME_LENGTH.pack(len(payload)) + payload)
    stream.flush()


def read_frame(stream: BinaryIO) -> bytes | None:
    """The next frame, or None at the end of the stream."""
    head = stream.read(FRAME_LENGTH.size)
    if len(head) < FRAME_LENGTH.size:
        return None
    (length,) = FRAME_LENGTH.unpack(head)
    if length > MAX_FRAME:
        raise ValueError(f"frame of {length} bytes is larger than {MAX_FRAME}")
    payload = stream.read(length)
    if len(payload) < length:
        return None
    return payload


def _limit_memory(megabytes: int) -> None:
    if megabytes <= 0:
        return
    import resource

    limit = megabytes * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


class Worker:
    """The localizers of one map, by method, prepared on first use. Per-image features are
    read from the store on demand through a cache of ``cache_mb``."""

    def __init__(
        self,
        db: str,
        map_name: str | None,
        overrides: list[str],
        cache_mb: int,
        *,
        indexes: bool = True,
    ) -> None:
        from visloc.store import MapStore

        self._store = MapStore.open(db)
        self.map_data = self._store.load_map(
            map_name, features="lazy", cache_bytes=cache_mb * 2**20, artefacts=indexes
        )
        self.overrides = overrides
        self._localizers: dict[str, Any] = {}

    def _localizer(self, method: str) -> Any:
        from visloc.methods import configure

        if method not in self._localizers:
            localizer = configure(method, self.overrides).create()
            localizer.prepare(self.map_data)
            self._localizers[method] = localizer
        return self._localizers[method]

    def locate(self, header: dict[str, Any], image: bytes) -> dict[str, Any]:
        """One query: the answer, or an error with its HTTP status."""
        from visloc.errors import VislocError
        from visloc.io.images import decode_query

        try:
            localizer = self._localizer(str(header["method"]))
            rgb, camera = decode_query(
                image, name="upload", options=localizer.settings.image, focal=header.get("focal")
            )
            answer = localizer.locate(rgb, camera).to_dict()
            return {"status": 200, "body": answer}
        except VislocError as exc:
            return {"status": exc.http_status, "body": _error(type(exc).__name__, str(exc))}
        except MemoryError:
            return {
                "status": 503,
                "body": _error("OutOfMemory", "the query needed more memory than a worker has"),
                "restart": True,
            }
        except Exception as exc:  # a bug: answered and logged, the worker carries on
            import traceback

            traceback.print_exc(file=sys.stderr)
            return {"status": 500, "body": _error("InternalError", f"{type(exc).__name__}: {exc}")}

    def close(self) -> None:
        """Release every localizer and the store."""
        for localizer in self._localizers.values():
            localizer.close()
        self._store.close()


def _error(kind: str, detail: str) -> dict[str, str]:
    return {"error": kind, "detail": detail[:500]}


def main(argv: list[str] | None = None) -> None:
    """Serve queries on stdin/stdout until stdin closes."""
    parser = argparse.ArgumentParser(prog="visloc.service.worker")
    parser.add_argument("--db", default=None, help=f"default: ${DB_ENVIRONMENT}")
    parser.add_argument("--map", default=None)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--memory-mb", type=int, default=0)
    parser.add_argument("--cache-mb", type=int, default=256)
    parser.add_argument("--prepare", action="append", default=[])
    # The map is searched in shards on a cluster: no index in this process.
    parser.add_argument("--no-index", action="store_true")
    args = parser.parse_args(argv)
    db = args.db or os.environ.get(DB_ENVIRONMENT)
    if not db:
        parser.error(f"--db or ${DB_ENVIRONMENT} names the database")
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    # Nothing else may write to the answer stream.
    sys.stdout = sys.stderr
    _limit_memory(args.memory_mb)
    from visloc.errors import VislocError

    try:
        worker = Worker(db, args.map, args.set, args.cache_mb, indexes=not args.no_index)
        for method in args.prepare:
            worker._localizer(method)
    except VislocError as exc:
        write_frame(stdout, json.dumps({"ready": False, "error": str(exc)}).encode())
        return
    write_frame(stdout, json.dumps({"ready": True, "pid": os.getpid()}).encode())
    try:
        while True:
            header_frame = read_frame(stdin)
            image = read_frame(stdin) if header_frame is not None else None
            if header_frame is None or image is None:
                break
            reply = worker.locate(json.loads(header_frame), image)
            write_frame(stdout, json.dumps(reply, default=float).encode())
            if reply.get("restart"):
                break
    finally:
        worker.close()


if __name__ == "__main__":
    main()
