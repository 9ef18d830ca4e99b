"""Who may call the service, and how often: API keys, rate limits per key and per address,
the origins a browser may call it from."""

from __future__ import annotations

import hashlib
import hmac
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from visloc.errors import NotFoundError, OptionError

#: Keys shorter than this are refused when the file is read (they would be guessable).
MIN_KEY_LENGTH = 16


def _digest(key: str) -> bytes:
    return hashlib.sha256(key.encode("utf-8", "surrogateescape")).digest()


class ApiKeys:
    """The keys in a file (one per line, ``#`` comments), kept as SHA-256 digests only."""

    def __init__(self, keys: list[str]) -> None:
        self._digests = [_digest(k) for k in keys]

    @classmethod
    def from_file(cls, path: Path) -> ApiKeys:
        """Read a key file; a key shorter than :data:`MIN_KEY_LENGTH` is an error."""
        if not Path(path).is_file():
            raise NotFoundError(f"no API key file at {path}")
        keys = []
        for line in Path(path).read_text(encoding="utf-8").splitlines():
            key = line.split("#", 1)[0].strip()
            if not key:
                continue
            if len(key) < MIN_KEY_LENGTH:
                raise OptionError(
                    f"{path}: every API key needs {MIN_KEY_LENGTH} characters or more"
                )
            keys.append(key)
        if not keys:
            raise OptionError(f"{path} holds no API key")
        return cls(keys)

    def identify(self, key: str | None) -> str | None:
        """A short id of the key (for logs and rate limits) if it is one of ours, else None."""
        if not key:
            return None
        digest = _digest(key)
        for known in self._digests:
            if hmac.compare_digest(known, digest):
                return "key-" + known.hex()[:8]
        return None


def key_from_headers(authorization: str | None, api_key: str | None) -> str | None:
    """The key a client sent: ``Authorization: Bearer KEY`` or ``X-API-Key: KEY``."""
    if api_key:
        return api_key.strip()
    if authorization and authorization[:7].lower() == "bearer ":
        return authorization[7:].strip()
    return None


@dataclass
class _Bucket:
    tokens: float
    updated: float


class RateLimiter:
    """A token bucket per client: ``rate`` requests a second on average, ``burst`` at once."""

    def __init__(self, rate: float, burst: int, max_clients: int = 10_000) -> None:
        self.rate = rate
        self.burst = max(1, burst)
        self.max_clients = max_clients
        self._buckets: dict[str, _Bucket] = {}
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        """Whether requests are limited at all."""
        return self.rate > 0

    def acquire(self, client: str) -> float:
        """0 when the request may go ahead, else the seconds until it could."""
        if not self.enabled:
            return 0.0
        now = time.monotonic()
        with self._lock:
            bucket = self._buckets.get(client)
            if bucket is None:
                if len(self._buckets) >= self.max_clients:  # bounded memory: forget idle ones
                    idle = sorted(self._buckets, key=lambda c: self._buckets[c].updated)
                    for old in idle[: len(idle) // 2]:
                        del self._buckets[old]
                bucket = self._buckets[client] = _Bucket(float(self.burst), now)
            bucket.tokens = min(self.burst, bucket.tokens + (now - bucket.updated) * self.rate)
            bucket.updated = now
            if bucket.tokens >= 1.0:
                bucket.tokens -= 1.0
                return 0.0
            return (1.0 - bucket.tokens) / self.rate


def origin_of(url: str) -> str:
    """``scheme://host[:port]`` of a URL, lower case, the default port left out; an
    OptionError for anything that is not an http(s) URL."""
    try:
        parts = urlsplit(url.strip())
        port = parts.port
    except ValueError as exc:
        raise OptionError(f"not an http(s) URL: {url[:80]!r}") from exc
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise OptionError(f"not an http(s) URL like https://visloc.example: {url[:80]!r}")
    host = bracketed(parts.hostname)
    default = 443 if parts.scheme == "https" else 80
    return f"{parts.scheme}://{host}" + ("" if port in (None, default) else f":{port}")


def bracketed(host: str) -> str:
    """A host name as it stands in a URL (an IPv6 address in brackets)."""
    return f"[{host}]" if ":" in host else host


def origin_allowed(
    origin: str | None,
    own: frozenset[str] | None,
    cors: str | None,
    *,
    scheme: str = "http",
    host: str | None = None,
) -> bool:
    """Whether a request's ``Origin`` may call the API: none sent (not a browser), one of the
    service's own origins (scheme, host and port), or the one ``--cors-origin`` allows. With
    ``own`` None (any Host answered) the request's own ``scheme://host`` counts as its own."""
    if not origin:
        return True
    sent = _origin_or_none(origin)
    if sent is None:
        return False  # "null", a file: page, garbage
    if cors is not None and sent == cors:
        return True
    if own is None:
        return host is not None and sent == _origin_or_none(f"{scheme}://{host}")
    return sent in own


def _origin_or_none(url: str) -> str | None:
    try:
        return origin_of(url)
    except OptionError:
        return None
