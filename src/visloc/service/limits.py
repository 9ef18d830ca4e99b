"""Limits on each request and one access-log line per request.

:class:`RequestGuard` is an ASGI middleware that gives every request an id (``X-Request-ID``),
refuses a ``Host`` the service does not answer to (a DNS-rebinding page names its own host),
refuses a body larger than the limit from its ``Content-Length`` or while it streams (413),
refuses a body that stalls (408), and writes one JSON access-log line. Limits on the
connection itself (deadlines, rate, connection counts) are :mod:`visloc.service.wire`'s.
"""

from __future__ import annotations

import asyncio
import json
import re
import sys
import time
import uuid
from collections.abc import Callable
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
_DIGITS = re.compile(r"^[0-9]{1,20}$")


def host_name(host: str) -> str:
    """The name in a ``Host`` header, lower case and without its port (``[::1]:80`` -> ``::1``)."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _json_response(
    status: int, kind: str, detail: str, headers: list[tuple[bytes, bytes]] | None = None
) -> list[dict[str, Any]]:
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
        allowed_hosts: frozenset[str] | None = None,
        on_done: Callable[[dict[str, Any]], None] | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.app = app
        #: Host names (lower case, no port) the service answers to; None: any.
        self.allowed_hosts = allowed_hosts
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
                    (b"x-content-type-options", b"nosniff"),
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

        # The connection closes after a refusal of the body: its rest is never read.
        closing = [(b"connection", b"close")]
        try:
            host = host_name(headers.get("host", ""))
            if self.allowed_hosts is not None and host not in self.allowed_hosts:
                detail = f"this service does not answer to host {host[:60]!r} (--allowed-hosts)"
                for message in _json_response(400, "HostNotAllowed", detail, closing):
                    await send_with_id(message)
                return
            length = headers.get("content-length")
            if length is not None and (not _DIGITS.match(length) or int(length) > self.max_body):
                raise BodyTooLarge()
            await self.app(scope, limited_receive, send_with_id)
        except BodyTooLarge:
            limit = f"{self.max_body / 2**20:.0f} MiB"
            detail = f"uploads up to {limit} are accepted"
            for message in _json_response(413, "UploadTooLarge", detail, closing):
                await send_with_id(message)
        except BodyStalled:
            for message in _json_response(
                408, "RequestTimeout", "the request body stalled", closing
            ):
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
