"""The HTTP service: a front end over a pool of localization worker processes.

* ``POST /locate`` — multipart form: one ``image`` part, optional ``method`` and ``focal``
  (pixels) — answers the Localization as JSON (``insufficient_features`` is an answer, 200).
* ``GET /health`` — the loaded map and the pool (never needs a key, stays fast under load).
* ``GET /`` — a page to take or pick a photo and see the answer on the map's top view;
  ``GET /map.json`` and ``GET /views/{id}`` are what it draws.
* ``GET /metrics`` — Prometheus metrics; ``GET /docs`` — the API, with no external assets.

Every refusal is a JSON body ``{"error": kind, "detail": message}`` with a 4xx status, or 503/504
with ``Retry-After`` when the pool is full or a query ran past its deadline. The front end holds
only the map's metadata; each worker process holds its own prepared localizers (see
:mod:`visloc.service.worker`), so queries run in parallel and one runaway query is killed
with its worker, not with the service.
"""

from __future__ import annotations

import sys
from typing import Any

from fastapi.responses import JSONResponse

from visloc.config import DB_ENVIRONMENT
from visloc.errors import ServiceError
from visloc.methods import DEFAULT_METHOD, configure
from visloc.service.form import FrameForm
from visloc.service.metrics import ServiceMetrics
from visloc.service.options import ServiceOptions
from visloc.service.pool import PoolBusyError, QueryTimeoutError, WorkerError, WorkerPool
from visloc.service.refusals import error
from visloc.service.security import RateLimiter
from visloc.service.sessions import SessionTable
from visloc.service.topview import top_view
from visloc.store import MapData, MapStore
from visloc.tracking import state_bytes
from visloc.tracking.tracker import split_settings, tracking_options

__all__ = ["LocalizationService", "ServiceOptions"]


class LocalizationService:
    """One map's metadata in the front end, and the pool of workers that answer queries."""

    def __init__(
        self,
        db: str,
        map_name: str | None,
        method: str = DEFAULT_METHOD,
        overrides: list[str] | None = None,
        options: ServiceOptions | None = None,
    ) -> None:
        self.options = options or ServiceOptions()
        self.overrides = overrides or []
        # Refuse a bad default or override before serving: the tracker's, and the method's.
        tracking, method_settings = split_settings(self.overrides)
        self.tracking = tracking_options(tracking)
        configure(method, method_settings)
        with MapStore.open(db) as store:
            self.map_data: MapData = store.load_map(map_name, features="none", artefacts=False)
        self.default_method = method
        self.top_view = top_view(self.map_data)
        # The database URL (and any password in it) goes by environment, not on the command
        # line, where every local user's `ps` would show it.
        command = [sys.executable, "-m", "visloc.service.worker"]
        command += ["--map", self.map_data.info.name, "--prepare", method]
        command += ["--memory-mb", str(self.options.worker_memory_mb)]
        command += ["--cache-mb", str(self.options.cache_mb)]
        if self.options.shards_on_cluster:
            command += ["--no-index"]
        for assignment in self.overrides:
            command += ["--set", assignment]
        self.pool = WorkerPool(
            command,
            size=self.options.pool_size,
            max_waiting=self.options.queue_size,
            deadline_s=self.options.deadline_s,
            environment={DB_ENVIRONMENT: db},
        )
        self.metrics = ServiceMetrics()
        self.sessions = SessionTable(
            self.options.max_sessions, self.options.sessions_per_key, self.options.session_ttl_s
        )
        self.limiter = RateLimiter(self.options.rate_limit, self.options.burst)
        self.auth_limiter = RateLimiter(self.options.auth_rate_limit, self.options.burst)

    async def start(self) -> None:
        """Start the workers; a map they cannot serve is an error here, not per request."""
        try:
            await self.pool.start()
        except WorkerError as exc:
            await self.pool.close()
            raise ServiceError(f"the service cannot start: {exc}") from exc

    async def locate(self, image: bytes, method: str, focal: float | None) -> JSONResponse:
        """One query through the pool, as the response to send."""
        reply = await self._ask({"op": "locate", "method": method, "focal": focal}, image)
        if isinstance(reply, JSONResponse):
            return reply
        body = reply["body"]
        if reply["status"] == 200:
            self.metrics.answer(method, body.get("timings") or {})
            return JSONResponse(content=body)
        return self._refused(reply)

    def open_session(self, owner: str) -> JSONResponse:
        """A new tracking session (``POST /sessions``)."""
        images = len(self.map_data.images)
        if images > self.tracking.max_images:
            return error(422, "MapTooLarge", f"a stream is not tracked over {images} images")
        key = self.sessions.open(owner)
        self.metrics.sessions.set(len(self.sessions))
        body = {
            "session": key,
            "idle_ttl_s": self.sessions.ttl_s,
            "state_bytes": state_bytes(images),
        }
        return JSONResponse(status_code=201, content=body)

    async def track(self, key: str, owner: str, form: FrameForm) -> JSONResponse:
        """One frame of a session's stream through the pool (``POST /sessions/{id}/frames``);
        the session's state moves on only when the frame was answered."""
        session = self.sessions.get(key, owner)
        async with session.lock:
            header = {
                "op": "track",
                "state": session.state,
                "timestamp": form.timestamp,
                "focal": form.focal,
                "odometry": form.odometry,
            }
            reply = await self._ask(header, form.image)
            if isinstance(reply, JSONResponse):
                return reply
            body = reply["body"]
            if reply["status"] != 200:
                return self._refused(reply)
            session.state = body["state"]
        frame = body["frame"]
        self.metrics.tracked(frame["status"], frame.get("timings") or {})
        return JSONResponse(content={"session": key, **frame})

    def close_session(self, key: str, owner: str) -> None:
        """Close a session (``DELETE /sessions/{id}``)."""
        self.sessions.close(key, owner)
        self.metrics.sessions.set(len(self.sessions))

    def _refused(self, reply: dict[str, Any]) -> JSONResponse:
        """A worker's error reply as the response (with its Retry-After), counted."""
        body = reply["body"]
        self.metrics.errors.labels(str(body.get("error", "error"))[:40]).inc()
        retry = reply.get("retry_after")
        headers = {"Retry-After": str(int(retry))} if retry is not None else None
        return JSONResponse(status_code=reply["status"], content=body, headers=headers)

    async def _ask(self, header: dict[str, Any], image: bytes) -> dict[str, Any] | JSONResponse:
        """A worker's reply to one request, or the response that says why there is none."""
        try:
            return await self.pool.locate(header, image)
        except PoolBusyError:
            self.metrics.errors.labels("busy").inc()
            return error(503, "Busy", "every worker is busy: try again shortly", retry_after=1)
        except QueryTimeoutError:
            self.metrics.errors.labels("deadline").inc()
            return error(
                504,
                "QueryTimeout",
                f"the query ran past the {self.options.deadline_s:g} s deadline",
                retry_after=5,
            )
        except WorkerError:
            self.metrics.errors.labels("worker").inc()
            return error(503, "WorkerRestarting", "the worker stopped: try again", retry_after=2)

    async def close(self) -> None:
        """Stop the workers."""
        await self.pool.close()
