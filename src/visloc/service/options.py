"""How the service runs: its workers and queue, its limits per request, connection and client,
and who may call it. Every number is a :func:`~visloc.config.bounded` field, checked once
when the options are made (a value out of range is an OptionError naming the CLI flag)."""

from __future__ import annotations

import contextlib
import socket
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from visloc.config import bounded, check_bounds
from visloc.engine import default_workers
from visloc.errors import OptionError
from visloc.service.security import ApiKeys, bracketed, origin_of
from visloc.service.wire import WireLimits

#: The CLI flag of each field whose name differs from it.
_FLAGS = {
    "max_waiting": "--queue",
    "deadline_s": "--deadline",
    "max_upload_bytes": "max_upload_bytes (--max-upload-mb x 2^20)",
    "header_timeout_s": "--read-timeout",
    "stall_timeout_s": "--read-timeout",
    "body_timeout_s": "--body-timeout",
    "min_body_rate": "--min-body-rate",
    "session_ttl_s": "--session-ttl",
}
#: Names every service answers to, whatever it is bound to.
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


def check_tls(cert: str, key: str) -> None:
    """Refuse (OptionError) a certificate and key that TLS cannot use, before serving."""
    import ssl

    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(cert, key)
    except (OSError, ssl.SSLError) as exc:
        reason = getattr(exc, "strerror", None) or getattr(exc, "reason", None) or exc
        raise OptionError(f"--tls-cert/--tls-key cannot be used: {reason}") from None


def flag_of(name: str) -> str:
    """The CLI flag that sets a ServiceOptions field."""
    return _FLAGS.get(name, "--" + name.replace("_", "-"))


def default_hosts(bind_host: str) -> tuple[str, ...]:
    """The Host names a service bound to ``bind_host`` answers to by default: the address
    itself and the loopback names; bound to every interface, this machine's name and
    addresses too (a phone on the same network uses one of them)."""
    names = [bind_host.lower(), *LOOPBACK_NAMES]
    if bind_host in ("0.0.0.0", "::", ""):
        hostname = socket.gethostname()
        names.append(hostname.lower())
        with contextlib.suppress(OSError):
            names += socket.gethostbyname_ex(hostname)[2]
    return tuple(dict.fromkeys(names))


@dataclass(frozen=True)
class ServiceOptions:
    """The service's settings (the ``visloc serve`` flags)."""

    #: Worker processes (0: one per core), and queries that may wait for one (0: 4 a worker).
    workers: int = bounded(0, 0, 256)
    max_waiting: int = bounded(0, 0, 100_000)
    #: A query still running after this many seconds is answered 504 and its worker replaced.
    deadline_s: float = bounded(30.0, 0.1, 3600)
    #: Bytes, as --max-upload-mb's 0.01-1024 MiB.
    max_upload_bytes: int = bounded(16 * 2**20, 10_486, 2**30)
    #: Seconds for the request headers, and the longest a body may stop arriving.
    header_timeout_s: float = bounded(10.0, 0.1, 600)
    stall_timeout_s: float = bounded(10.0, 0.1, 600)
    #: Seconds for a whole request body, and the rate it must average after a grace period.
    body_timeout_s: float = bounded(30.0, 0.5, 3600)
    min_body_rate: int = bounded(1024, 0, 2**30)
    #: Open connections at once, in all and from one client address.
    max_connections: int = bounded(512, 1, 100_000)
    max_connections_per_ip: int = bounded(64, 1, 100_000)
    #: Address-space limit of each worker (0: none), and its cache of map features.
    worker_memory_mb: int = bounded(0, 0, 1_000_000)
    cache_mb: int = bounded(256, 0, 1_000_000)
    #: Requests a second per key (or per client address without keys), and the burst.
    rate_limit: float = bounded(0.0, 0, 100_000)
    burst: int = bounded(20, 1, 100_000)
    #: Requests a second, per client address, that may fail authentication (with keys).
    auth_rate_limit: float = bounded(1.0, 0.01, 100_000)
    #: The address the service listens on, and the URL browsers reach it at (its origin is
    #: the one the page calls from; default: http://HOST:PORT for each allowed host name).
    bind_host: str = "127.0.0.1"
    port: int = bounded(8000, 1, 65535)
    public_url: str | None = None
    #: One other origin allowed to call the service (CORS).
    cors_origin: str | None = None
    #: Host header names answered (None: the bind address, loopback names and, bound to every
    #: interface, this machine's names; "*": any).
    allowed_hosts: tuple[str, ...] | None = None
    docs: bool = True
    api_keys: ApiKeys | None = field(default=None, compare=False)
    #: Workers read no index: the map is searched in shards on a Ray cluster.
    shards_on_cluster: bool = False
    #: Tracking sessions open at once, in all and per key (or client address), and the
    #: seconds one may stay idle before it is freed.
    max_sessions: int = bounded(64, 1, 100_000)
    sessions_per_key: int = bounded(8, 1, 100_000)
    session_ttl_s: float = bounded(300.0, 1.0, 86_400.0)
    #: A certificate chain and its private key (PEM files): serve HTTPS (a phone's browser
    #: gives the camera only to a secure context).
    tls_cert: str | None = None
    tls_key: str | None = None

    def __post_init__(self) -> None:
        check_bounds(self, flag_of)
        for name in ("public_url", "cors_origin"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, origin_of(getattr(self, name)))
        if self.allowed_hosts is not None:
            hosts = tuple(h.strip().lower().strip("[]") for h in self.allowed_hosts if h.strip())
            object.__setattr__(self, "allowed_hosts", hosts)
        if (self.tls_cert is None) != (self.tls_key is None):
            raise OptionError("--tls-cert and --tls-key go together")
        if self.tls_cert is not None:
            check_tls(self.tls_cert, self.tls_key or "")

    @property
    def scheme(self) -> str:
        """``https`` with a certificate, else ``http``."""
        return "https" if self.tls_cert is not None else "http"

    @property
    def pool_size(self) -> int:
        """The number of worker processes."""
        return self.workers if self.workers > 0 else default_workers()

    @property
    def queue_size(self) -> int:
        """How many queries may wait for a worker."""
        return self.max_waiting if self.max_waiting > 0 else 4 * self.pool_size

    @property
    def wire(self) -> WireLimits:
        """The limits on each connection."""
        return WireLimits(
            header_timeout_s=self.header_timeout_s,
            body_timeout_s=self.body_timeout_s,
            min_body_rate=self.min_body_rate,
            rate_grace_s=min(5.0, self.body_timeout_s / 2),
            max_connections=self.max_connections,
            max_connections_per_ip=self.max_connections_per_ip,
        )

    @property
    def host_names(self) -> frozenset[str] | None:
        """The Host names answered (the public URL's among them), None for any."""
        if self.allowed_hosts is not None and "*" in self.allowed_hosts:
            return None
        names = (
            self.allowed_hosts if self.allowed_hosts is not None else default_hosts(self.bind_host)
        )
        public = urlsplit(self.public_url).hostname if self.public_url else None
        return frozenset((*names, *([public] if public else [])))

    @property
    def own_origins(self) -> frozenset[str] | None:
        """The origins of the service's own page: the public URL's, or http://NAME:PORT for
        each Host name answered (None when any host is answered: then the request's own)."""
        if self.public_url is not None:
            return frozenset([self.public_url])
        names = self.host_names
        if names is None:
            return None
        return frozenset(origin_of(f"{self.scheme}://{bracketed(n)}:{self.port}") for n in names)
