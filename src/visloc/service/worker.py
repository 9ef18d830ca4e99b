"""A localization worker process: ``python -m visloc.service.worker --map NAME ...`` (the
database URL in ``$VISLOC_DB``).

The HTTP front end holds no map arrays; it hands each request to one of several such workers
over the worker's standard input and output, in length-prefixed frames (no pickling: a JSON
header naming the ``op`` — see :data:`OPS` — then one binary payload, the raw image bytes; the
answer is one JSON frame). A worker is one map session: it prepares each method's localizer
once, answers one request at a time, and is killed and replaced by the front end when a
request runs past its deadline or the worker exceeds its memory limit. A route that needs a
prepared localizer adds an op here and calls it from the front end.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
from collections.abc import Callable
from typing import Any

from visloc.config import DB_ENVIRONMENT
from visloc.errors import DatabaseError, DatabaseUnavailableError, VislocError
from visloc.service.frames import ACKNOWLEDGED, read_frame, write_frame
from visloc.session import MapSession
from visloc.tracking import TrackState, open_tracker, split_settings

#: Seconds a client is told to wait before it asks again while the database is away.
DATABASE_RETRY_S = 5


def _limit_memory(megabytes: int) -> None:
    if megabytes <= 0:
        return
    import resource

    limit = megabytes * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


class Worker:
    """One map session (:class:`visloc.session.MapSession`) answering the front end's
    requests: each names an ``op`` of :data:`OPS` and carries one binary payload."""

    def __init__(
        self,
        db: str,
        map_name: str | None,
        overrides: list[str],
        cache_mb: int,
        *,
        indexes: bool = True,
    ) -> None:
        # The service's --set: the tracker's section for sessions, the rest for every method.
        self._tracking, method_settings = split_settings(overrides)
        self.session = MapSession.open(
            db, map_name, cache_mb=cache_mb, indexes=indexes, settings=method_settings
        )
        self._tracker: Any = None  # made on the first frame of a stream

    def prepare(self, method: str) -> None:
        """Make a method's localizer ready before the first query."""
        self.session.localizer(method)

    def handle(self, header: dict[str, Any], payload: bytes) -> dict[str, Any]:
        """One request: its op's answer, or an error with its HTTP status."""
        op = OPS.get(str(header.get("op", "locate")))
        if op is None:
            return {"status": 400, "body": _error("UnknownOp", f"no op {header.get('op')!r}")}
        try:
            return {"status": 200, "body": op(self, header, payload)}
        except DatabaseError as exc:
            # The message names the server (host, port, driver text): the log has it, the
            # client is told to come back.
            print(f"visloc: {exc}", file=sys.stderr, flush=True)
            return {
                "status": 503,
                "body": _error("DatabaseUnavailable", DatabaseUnavailableError.public_detail),
                "retry_after": DATABASE_RETRY_S,
            }
        except VislocError as exc:
            return {"status": exc.http_status, "body": _error(type(exc).__name__, str(exc))}
        except MemoryError:
            return {
                "status": 503,
                "body": _error("OutOfMemory", "the query needed more memory than a worker has"),
                "restart": True,
            }
        except Exception:  # a bug: answered and logged, the worker carries on
            traceback.print_exc(file=sys.stderr)
            return {"status": 500, "body": _error("InternalError", "an internal error (logged)")}

    def locate(self, header: dict[str, Any], image: bytes) -> dict[str, Any]:
        """``locate``: one uploaded image, with the method and focal length of its form."""
        answer = self.session.locate(
            image, method=str(header["method"]), focal=header.get("focal"), name="upload"
        )
        return answer.to_dict()

    def track(self, header: dict[str, Any], image: bytes) -> dict[str, Any]:
        """``track``: one frame of a stream folded into the state the front end sent (none:
        a fresh one); the frame's answer and the new state. Any worker can take any frame:
        the state travels with it."""
        if self._tracker is None:
            self._tracker = open_tracker(self.session, self._tracking)
        tracker = self._tracker
        state = header.get("state")
        if state is None:
            tracker.reset()
        else:
            tracker.state = TrackState.from_json(state, len(self.session.data.images))
        frame = tracker.update(
            image,
            timestamp=header.get("timestamp"),
            focal=header.get("focal"),
            odometry=header.get("odometry"),
        )
        return {"frame": frame.to_dict(), "state": tracker.state.to_json()}

    def close(self) -> None:
        """Release every localizer and the store."""
        self.session.close()


#: What the front end may ask a worker: an op's name -> (worker, header, payload) -> JSON body.
OPS: dict[str, Callable[[Worker, dict[str, Any], bytes], dict[str, Any]]] = {
    "locate": Worker.locate,
    "track": Worker.track,
}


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
    try:
        worker = Worker(db, args.map, args.set, args.cache_mb, indexes=not args.no_index)
        for method in args.prepare:
            worker.prepare(method)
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
            write_frame(stdout, ACKNOWLEDGED)
            reply = worker.handle(json.loads(header_frame), image)
            write_frame(stdout, json.dumps(reply, default=float).encode())
            if reply.get("restart"):
                break
    finally:
        worker.close()


if __name__ == "__main__":
    main()
