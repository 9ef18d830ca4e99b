"""Limits on the wire and one access-log line per request.

* :func:`guarded_protocol`: uvicorn's HTTP/1.1 protocol with a deadline for the request
  headers (a client that sends them slowly, or not at all, is disconnected);
* :class:`RequestGuard`: an ASGI middleware that gives every request an id (``X-Request-ID``),
  refuses a body larger than the limit from its ``Content-Length`` or while it streams (413),
  refuses a body that stalls (408), and writes one JSON access-log line.
"""

from __future__ import annotations

import asyncio
import json
import re
import sys
import time
import uuid
from collections.abc import Awaitable, Callable
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

Scope = dict[str, Any]
Message = dict[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


def guarded_protocol(header_timeout_s: float) -> type[H11Protocol]:
    """An H11Protocol that closes a connection whose request headers take longer than
    ``header_timeout_s`` (for the first request and every keep-alive one after it)."""

    class GuardedH11Protocol(H11Protocol):
        _header_timer: asyncio.TimerHandle | None = None

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm()

        def _arm(self) -> None:
            self._disarm()
            self._header_timer = self.loop.call_later(header_timeout_s, self._too_slow)

        def _disarm(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _waiting_for_headers(self) -> bool:
            return self.cycle is None or self.cycle.response_complete

        def _too_slow(self) -> None:
            self._header_timer = None
            if self._waiting_for_headers() and not self.transport.is_closing():
                if self.conn.our_state in (h11.IDLE, h11.SEND_RESPONSE):
                    self.send_400_response("request headers took too long")
                self.transport.close()

        def data_received(self, data: bytes) -> None:
            super().data_received(data)
            if not self._waiting_for_headers():
                self._disarm()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

    return GuardedH11Protocol


def _json_response(status: int, kind: str, detail: str, headers: list | None = None) -> list:
    body = json.dumps({"error": kind, "detail": detail[:300]}).encode()
    return [
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                *(headers or []),
            ],
        },
        {"type": "http.response.body", "body": body},
    ]


class BodyTooLarge(Exception):  # noqa: N818 - control flow inside the middleware
    """The body passed the limit (the request state's ``body_refused`` says so too, for
    parsers that turn the exception into their own)."""


class BodyStalled(Exception):  # noqa: N818
    """The body stopped arriving."""


class RequestGuard:
    """Request ids, body limits and the access log around an ASGI app."""

    def __init__(
        self,
        app: ASGIApp,
        *,
        max_body: int,
        body_timeout_s: float,
        on_done: Callable[[dict[str, Any]], None] | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.app = app
        self.max_body = max_body
        self.body_timeout_s = body_timeout_s
        self.on_done = on_done
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        given = headers.get("x-request-id", "")
        request_id = given if _REQUEST_ID.match(given) else uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = request_id
        record: dict[str, Any] = {"status": 500, "bytes_in": 0, "bytes_out": 0}

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                record["status"] = message["status"]
                message = dict(message)
                message["headers"] = [
                    *message.get("headers", []),
                    (b"x-request-id", request_id.encode()),
                ]
            elif message["type"] == "http.response.body":
                record["bytes_out"] += len(message.get("body", b""))
            await send(message)

        async def limited_receive() -> Message:
            try:
                message = await asyncio.wait_for(receive(), self.body_timeout_s)
            except TimeoutError as exc:
                scope["state"]["body_refused"] = "stalled"
                raise BodyStalled() from exc
            if message["type"] == "http.request":
                record["bytes_in"] += len(message.get("body", b""))
                if record["bytes_in"] > self.max_body:
                    scope["state"]["body_refused"] = "too_large"
                    raise BodyTooLarge()
            return message

        try:
            length = headers.get("content-length")
            if length is not None and (not length.isdigit() or int(length) > self.max_body):
                raise BodyTooLarge()
            await self.app(scope, limited_receive, send_with_id)
        except BodyTooLarge:
            limit = f"{self.max_body / 2**20:.0f} MiB"
            for message in _json_response(
                413, "UploadTooLarge", f"uploads up to {limit} are accepted"
            ):
                await send_with_id(message)
        except BodyStalled:
            for message in _json_response(408, "RequestTimeout", "the request body stalled"):
                await send_with_id(message)
        finally:
            entry = {
                "ts": round(time.time(), 3),
                "request_id": request_id,
                "method": scope.get("method"),
                "path": scope.get("path", "")[:200],
                "status": record["status"],
                "ms": round((time.perf_counter() - started) * 1000.0, 2),
                "bytes_in": record["bytes_in"],
                "bytes_out": record["bytes_out"],
                "client": (scope.get("client") or ["?"])[0],
                "key": scope["state"].get("key_id"),
            }
            if self.on_done is not None:
                self.on_done(entry)
            self.log(json.dumps(entry))
