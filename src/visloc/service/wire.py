"""Limits on the connection itself, below the ASGI app: uvicorn's HTTP/1.1 protocol with

* a deadline for the request headers (for the first request and every keep-alive one);
* a deadline for the whole request body and a minimum transfer rate (a client that sends one
  byte every few seconds is cut off, not only one that stalls completely);
* TCP_NODELAY on every connection (a listening socket made with protocol 0 does not pass it
  on, and Nagle's algorithm meeting the client's delayed ACK cost every keep-alive request
  ~40 ms);
* a cap on open connections, overall and per client address (refused with 503 and
  ``Retry-After`` as soon as the connection opens). Idle connections (waiting for a request)
  give way first: a connection over the cap closes the oldest idle one instead, idle ones
  time out sooner once three quarters of the cap are taken, and where none is idle a small
  reserve of connections still answers ``/health``;
* a bounded close whenever the server stops reading a request (a refusal sent before the body
  was read — 413 from ``Content-Length``, 401, 408 — or a cut-off): the server half-closes,
  drains what is still in flight for at most :attr:`WireLimits.linger_s` or
  :attr:`WireLimits.linger_bytes`, then closes. The client reads the answer (closing at once with
  unread data would reset the connection and lose it), and nobody can make the server read a
  declared body it has already refused.

Every refusal made here is the service's JSON error ``{"error", "detail"}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, ClassVar

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

_REASONS = {400: b"Bad Request", 408: b"Request Timeout", 503: b"Service Unavailable"}


@dataclass(frozen=True)
class WireLimits:
    """What one connection may cost: time for headers and body, rate, and how many at once."""

    #: Seconds a client may take to send a request's headers.
    header_timeout_s: float = 10.0
    #: Seconds a client may take to send a whole request body, however steadily it sends.
    body_timeout_s: float = 30.0
    #: Bytes a second a body must average once ``rate_grace_s`` has passed.
    min_body_rate: int = 1024
    rate_grace_s: float = 5.0
    #: Open connections at once, in all and from one client address.
    max_connections: int = 512
    max_connections_per_ip: int = 64
    #: After the server stops reading a request: how long, and how much, it drains before it
    #: closes the connection.
    linger_s: float = 1.0
    linger_bytes: int = 1 << 20
    #: Seconds an idle connection may wait for its next request once three quarters of
    #: ``max_connections`` are open (``header_timeout_s`` otherwise).
    idle_timeout_under_pressure_s: float = 1.0
    #: Connections past ``max_connections``, when none is idle to close, that answer
    #: ``/health`` only (503 for anything else).
    health_reserve: int = 8


class Connections:
    """One server's open connections: how many from each client address, and the idle ones
    (open, waiting for a request), oldest first."""

    def __init__(self) -> None:
        self.by_client: Counter[str] = Counter()
        self.idle: dict[GuardedH11Protocol, None] = {}

    def total(self) -> int:
        """Open connections in all."""
        return self.by_client.total()

    def close_oldest_idle(self, keep: GuardedH11Protocol) -> bool:
        """Close the longest-idle connection other than ``keep``; whether there was one."""
        for connection in self.idle:
            if connection is not keep:
                connection.close_idle()
                return True
        return False


async def _health_only_refusal(send: Any) -> None:
    body = json.dumps(
        {
            "error": "TooManyConnections",
            "detail": "the service has too many connections: this one answers /health only",
        }
    ).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"retry-after", b"1"),
        (b"connection", b"close"),
    ]
    await send({"type": "http.response.start", "status": 503, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def health_only(app: Any) -> Any:
    """``app`` for ``/health`` alone: any other request is answered 503 (a reserve
    connection's)."""

    async def reserve(scope: Any, receive: Any, send: Any) -> None:
        if scope.get("type") != "http" or scope.get("path") == "/health":
            await app(scope, receive, send)
        else:
            await _health_only_refusal(send)

    return reserve


def no_delay(transport: asyncio.BaseTransport) -> None:
    """TCP_NODELAY on a connection's socket (TLS transports included)."""
    sock = transport.get_extra_info("socket")
    if sock is not None and sock.family in (socket.AF_INET, socket.AF_INET6):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def json_refusal(status: int, kind: str, detail: str, retry_after: int | None = None) -> bytes:
    """A whole HTTP/1.1 response carrying the service's JSON error, closing the connection."""
    body = json.dumps({"error": kind, "detail": detail[:300]}).encode()
    head = [
        b"HTTP/1.1 %d %s" % (status, _REASONS.get(status, b"Error")),
        b"content-type: application/json",
        b"content-length: %d" % len(body),
        b"connection: close",
    ]
    if retry_after is not None:
        head.append(b"retry-after: %d" % retry_after)
    return b"\r\n".join(head) + b"\r\n\r\n" + body


class GuardedH11Protocol(H11Protocol):
    """uvicorn's HTTP/1.1 protocol with the limits of :class:`WireLimits` (a subclass per
    server, made by :func:`guarded_protocol`, holds them and the connection counts)."""

    limits: ClassVar[WireLimits]
    #: The open connections, shared by every connection of one server.
    house: ClassVar[Connections]
    #: How often a body's progress is checked (seconds).
    tick_s: ClassVar[float]
    _timer: asyncio.TimerHandle | None = None
    _peer: str | None = None
    _body_started: float | None = None
    _body_bytes = 0
    _lingering: int | None = None  # bytes drained since the server stopped reading

    # uvicorn declares BaseTransport; a TCP connection is a Transport.
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        no_delay(transport)
        house, limits = self.house, self.limits
        self._peer = self.client[0] if self.client else "?"
        house.by_client[self._peer] += 1
        if house.by_client[self._peer] > limits.max_connections_per_ip:
            self._refuse(503, "TooManyConnections", "too many connections from your address")
        elif house.total() <= limits.max_connections or house.close_oldest_idle(self):
            self._wait_for_request()
        elif house.total() <= limits.max_connections + limits.health_reserve:
            self.app = health_only(self.app)
            self._wait_for_request()
        else:
            self._refuse(503, "TooManyConnections", "the service has too many connections")

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        self._release()
        super().connection_lost(exc)

    def _release(self) -> None:
        """This connection no longer counts (closed, or closing)."""
        self.house.idle.pop(self, None)
        if self._peer is not None:
            self.house.by_client[self._peer] -= 1
            if self.house.by_client[self._peer] <= 0:
                del self.house.by_client[self._peer]
            self._peer = None

    def _wait_for_request(self) -> None:
        """Idle: waiting for the next request's headers, for less time under pressure."""
        self.house.idle[self] = None
        limits = self.limits
        pressed = 4 * self.house.total() >= 3 * limits.max_connections
        timeout = limits.idle_timeout_under_pressure_s if pressed else limits.header_timeout_s
        self._arm(min(timeout, limits.header_timeout_s), self._headers_too_slow)

    def close_idle(self) -> None:
        """Close this idle connection to make room (no request is in flight on it)."""
        self._disarm()
        self._release()
        self.transport.close()

    # -- timers ---------------------------------------------------------------------------
    def _arm(self, delay: float, callback: object) -> None:
        self._disarm()
        self._timer = self.loop.call_later(delay, callback)  # type: ignore[arg-type]  # a method

    def _disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _waiting_for_headers(self) -> bool:
        return self.cycle is None or self.cycle.response_complete

    def _headers_too_slow(self) -> None:
        self._timer = None
        if self._waiting_for_headers():
            self._refuse(408, "RequestTimeout", "the request headers took too long")

    def _check_body(self) -> None:
        self._timer = None
        if self._body_started is None:
            return
        elapsed = time.monotonic() - self._body_started
        if elapsed > self.limits.body_timeout_s:
            detail = f"the request body took longer than {self.limits.body_timeout_s:g} s"
            self._refuse(408, "RequestTimeout", detail)
            return
        # Only while the app waits for the body: a paused read is the server's doing.
        slow = self._body_bytes < self.limits.min_body_rate * elapsed and not self.flow.read_paused
        if elapsed > self.limits.rate_grace_s and slow:
            detail = f"the request body arrived slower than {self.limits.min_body_rate} bytes/s"
            self._refuse(408, "RequestTimeout", detail)
            return
        self._arm(self.tick_s, self._check_body)

    # -- data -----------------------------------------------------------------------------
    def data_received(self, data: bytes) -> None:
        if self._lingering is not None:
            self._lingering += len(data)
            if self._lingering > self.limits.linger_bytes:
                self.transport.close()
            return
        if data:
            self.house.idle.pop(self, None)  # a request begins
        super().data_received(data)
        if self._waiting_for_headers() or self.transport.is_closing():
            return
        if self.conn.their_state is h11.SEND_BODY:
            if self._body_started is None:
                self._body_started = time.monotonic()
                self._arm(self.tick_s, self._check_body)
            self._body_bytes += len(data)
        elif self._body_started is not None or self._timer is not None:
            self._body_started = None  # the body is complete
            self._disarm()

    def on_response_complete(self) -> None:
        unread_body = self.conn.their_state is h11.SEND_BODY
        self._body_started, self._body_bytes = None, 0
        super().on_response_complete()
        if self.transport.is_closing() or self._lingering is not None:
            return
        if unread_body:
            self._linger_then_close()
        else:
            self._wait_for_request()

    # -- closing --------------------------------------------------------------------------
    def send_400_response(self, msg: str) -> None:  # uvicorn's, for malformed requests
        """The JSON error instead of uvicorn's plain text, then a bounded close."""
        self._refuse(400, "BadRequest", msg)

    def _refuse(self, status: int, kind: str, detail: str) -> None:
        """Answer with a JSON error unless a response has begun, then close (bounded)."""
        if self.transport.is_closing() or self._lingering is not None:
            return
        cycle = self.cycle  # the last request's, possibly complete (keep-alive)
        responding = cycle is not None and cycle.response_started and not cycle.response_complete
        if not responding:
            retry_after = 1 if status == 503 else None
            self.transport.write(json_refusal(status, kind, detail, retry_after))
        if self.cycle is not None and not self.cycle.response_complete:
            # The app is told the client is gone; whatever it sends is dropped.
            self.cycle.disconnected = True
            self.cycle.message_event.set()
        self._linger_then_close()

    def _linger_then_close(self) -> None:
        self._disarm()
        self._lingering = 0
        self.flow.resume_reading()
        if self.transport.can_write_eof():
            self.transport.write_eof()
        self._timer = self.loop.call_later(self.limits.linger_s, self.transport.close)


def guarded_protocol(limits: WireLimits) -> type[H11Protocol]:
    """An H11Protocol class enforcing ``limits``; its connection counts are shared by every
    connection of the server that uses the class."""
    attributes = {
        "limits": limits,
        "house": Connections(),
        "tick_s": min(1.0, limits.body_timeout_s / 4, limits.header_timeout_s / 4),
    }
    return type("GuardedH11Protocol", (GuardedH11Protocol,), attributes)
