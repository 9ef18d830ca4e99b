"""Tracking sessions of the service: a stream's state kept in the front end, between frames.

A session is an id, its owner (the API key, or the client address without keys), its
tracker state (the belief as JSON, about 4 x 11 x map images bytes before base64) and when it
was last used. Workers hold no session: the state goes to whichever worker takes the next frame
and comes back with the answer, so the local pool and workers on a Ray cluster serve any frame.
Bounded: sessions in all and per owner, and a session idle past its TTL is freed (at the next
request that looks at the table).
"""

from __future__ import annotations

import asyncio
import secrets
import time
from dataclasses import dataclass, field
from typing import Any

from visloc.service.refusals import Refused

#: A session id in a path: what ``secrets.token_urlsafe(16)`` makes.
SESSION_ID = r"^[A-Za-z0-9_-]{22}$"


@dataclass
class TrackSession:
    """One stream being tracked."""

    owner: str
    state: dict[str, Any] | None = None
    last_used: float = field(default_factory=time.monotonic)
    #: Frames of one stream are folded one at a time, in the order they arrive.
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)


class SessionTable:
    """The open sessions, bounded in count (all, per owner) and idle time."""

    def __init__(self, max_sessions: int, per_owner: int, ttl_s: float) -> None:
        self.max_sessions = max_sessions
        self.per_owner = per_owner
        self.ttl_s = ttl_s
        self._sessions: dict[str, TrackSession] = {}

    def __len__(self) -> int:
        self.expire()
        return len(self._sessions)

    def expire(self, now: float | None = None) -> int:
        """Free the sessions idle past the TTL (not one with a frame in flight); how many."""
        now = time.monotonic() if now is None else now
        idle = [
            key
            for key, s in self._sessions.items()
            if now - s.last_used > self.ttl_s and not s.lock.locked()
        ]
        for key in idle:
            del self._sessions[key]
        return len(idle)

    def open(self, owner: str) -> str:
        """A new session's id; 429 when the owner has its share open, 503 when the service
        has every session it may hold (both with Retry-After: when the oldest could expire)."""
        self.expire()
        retry = max(1, int(self.ttl_s))
        if sum(s.owner == owner for s in self._sessions.values()) >= self.per_owner:
            raise Refused(
                429,
                "TooManySessions",
                f"at most {self.per_owner} open sessions per client: close one (DELETE)",
                retry,
            )
        if len(self._sessions) >= self.max_sessions:
            raise Refused(503, "SessionsFull", "the service holds every session it may", retry)
        key = secrets.token_urlsafe(16)
        self._sessions[key] = TrackSession(owner)
        return key

    def get(self, key: str, owner: str) -> TrackSession:
        """The owner's open session (404 for an unknown, expired or someone else's id)."""
        self.expire()
        found = self._sessions.get(key)
        if found is None or found.owner != owner:
            raise Refused(404, "SessionNotFound", "no such session (closed, or idle too long)")
        found.last_used = time.monotonic()
        return found

    def close(self, key: str, owner: str) -> None:
        """Close the owner's session (404 as :meth:`get`)."""
        self.get(key, owner)
        del self._sessions[key]
