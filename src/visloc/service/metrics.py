"""Prometheus metrics of the service (``GET /metrics``), in a registry of its own."""

from __future__ import annotations

from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

#: Latency buckets (seconds) from a fast rejection to a slow ASIFT query.
BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0)

#: Routes reported by name; anything else is "other" (the label set stays bounded).
ROUTES = frozenset(
    {"/locate", "/health", "/metrics", "/", "/map.json", "/docs", "/openapi.json", "/sessions"}
)


class ServiceMetrics:
    """Requests by route and status, latency per route and per method and stage, the queue,
    and errors by kind."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "visloc_requests", "HTTP requests", ["route", "status"], registry=self.registry
        )
        self.latency = Histogram(
            "visloc_request_seconds",
            "HTTP request latency",
            ["route"],
            buckets=BUCKETS,
            registry=self.registry,
        )
        self.stages = Histogram(
            "visloc_stage_seconds",
            "Localization stage times",
            ["method", "stage"],
            buckets=BUCKETS,
            registry=self.registry,
        )
        self.errors = Counter(
            "visloc_errors", "Refused or failed requests", ["kind"], registry=self.registry
        )
        self.queue = Gauge(
            "visloc_queue_depth", "Queries waiting for a worker", registry=self.registry
        )
        self.workers = Gauge("visloc_workers", "Worker processes alive", registry=self.registry)
        self.idle = Gauge(
            "visloc_idle_workers", "Workers ready for a query", registry=self.registry
        )
        self.sessions = Gauge("visloc_sessions", "Open tracking sessions", registry=self.registry)
        self.frames = Counter(
            "visloc_tracked_frames", "Frames of tracked streams", ["status"], registry=self.registry
        )

    def request_done(self, entry: dict[str, Any]) -> None:
        """Count one access-log entry."""
        route = entry["path"] if entry["path"] in ROUTES else "other"
        if route == "other" and str(entry["path"]).startswith("/views/"):
            route = "/views"
        elif route == "other" and str(entry["path"]).startswith("/sessions/"):
            route = "/sessions/frames" if entry["path"].endswith("/frames") else "/sessions/id"
        self.requests.labels(route, str(entry["status"])).inc()
        self.latency.labels(route).observe(entry["ms"] / 1000.0)

    def answer(self, method: str, timings: dict[str, float]) -> None:
        """Record the stage times of one answer."""
        for stage, ms in timings.items():
            name = stage.removesuffix("_ms")[:40]
            self.stages.labels(method[:40], name).observe(float(ms) / 1000.0)

    def tracked(self, status: str, timings: dict[str, float]) -> None:
        """Count one tracked frame by its status, with its stage times."""
        self.frames.labels(status[:20]).inc()
        self.answer("visloc-track", timings)

    def render(self, pool: dict[str, Any] | None = None) -> bytes:
        """The Prometheus text format."""
        if pool is not None:
            self.queue.set(pool.get("waiting", 0))
            self.idle.set(pool.get("idle", 0))
            self.workers.set(pool.get("workers", 0))
        return generate_latest(self.registry)
