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

import html
import math
import sys
import traceback
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException

from visloc.engine import default_workers
from visloc.errors import ServiceError, VislocError
from visloc.io.images import check_focal
from visloc.methods import DEFAULT_METHOD, configure, methods
from visloc.service.limits import BodyStalled, BodyTooLarge
from visloc.service.metrics import ServiceMetrics
from visloc.service.page import PAGE
from visloc.service.pool import PoolBusyError, QueryTimeoutError, WorkerError, WorkerPool
from visloc.service.security import ApiKeys, RateLimiter, key_from_headers, origin_allowed
from visloc.service.topview import thumbnail, top_view
from visloc.store import MapData, MapStore

#: The form fields /locate accepts, and the longest value of a text field.
FIELDS = ("image", "method", "focal")
MAX_FIELD_CHARS = 64


@dataclass(frozen=True)
class ServiceOptions:
    """How the service runs: its workers and queue, and its limits per request and client."""

    #: Worker processes (0: one per core), and queries that may wait for one (0: 4 a worker).
    workers: int = 0
    max_waiting: int = 0
    #: A query still running after this many seconds is answered 504 and its worker replaced.
    deadline_s: float = 30.0
    max_upload_bytes: int = 16 * 2**20
    header_timeout_s: float = 10.0
    body_timeout_s: float = 10.0
    #: Address-space limit of each worker (0: none), and its cache of map features.
    worker_memory_mb: int = 0
    cache_mb: int = 256
    #: Requests a second per key (or per client address without keys), and the burst.
    rate_limit: float = 0.0
    burst: int = 20
    cors_origin: str | None = None
    docs: bool = True
    api_keys: ApiKeys | None = field(default=None, compare=False)
    #: Workers read no index: the map is searched in shards on a Ray cluster.
    shards_on_cluster: bool = False

    @property
    def pool_size(self) -> int:
        """The number of worker processes."""
        return self.workers if self.workers > 0 else default_workers()

    @property
    def queue_size(self) -> int:
        """How many queries may wait for a worker."""
        return self.max_waiting if self.max_waiting > 0 else 4 * self.pool_size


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
        configure(method, self.overrides)  # refuse a bad default or override before serving
        with MapStore.open(db) as store:
            self.map_data: MapData = store.load_map(map_name, features="none", artefacts=False)
        self.default_method = method
        self.top_view = top_view(self.map_data)
        command = [sys.executable, "-m", "visloc.service.worker", "--db", db]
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
        )
        self.metrics = ServiceMetrics()
        self.limiter = RateLimiter(self.options.rate_limit, self.options.burst)

    async def start(self) -> None:
        """Start the workers; a map they cannot serve is an error here, not per request."""
        try:
            await self.pool.start()
        except WorkerError as exc:
            await self.pool.close()
            raise ServiceError(f"the service cannot start: {exc}") from exc

    async def locate(self, image: bytes, method: str, focal: float | None) -> JSONResponse:
        """One query through the pool, as the response to send."""
        try:
            reply = await self.pool.locate({"method": method, "focal": focal}, image)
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
        body = reply["body"]
        if reply["status"] == 200:
            self.metrics.answer(method, body.get("timings") or {})
        else:
            self.metrics.errors.labels(str(body.get("error", "error"))[:40]).inc()
        return JSONResponse(status_code=reply["status"], content=body)

    async def close(self) -> None:
        """Stop the workers."""
        await self.pool.close()


def error(status: int, kind: str, detail: str, retry_after: int | None = None) -> JSONResponse:
    """The JSON error every refusal uses (details truncated: nothing is echoed at length)."""
    headers = {"Retry-After": str(retry_after)} if retry_after is not None else None
    return JSONResponse(
        status_code=status, content={"error": kind, "detail": detail[:300]}, headers=headers
    )


class Refused(Exception):  # noqa: N818 - an HTTP refusal, carried to one handler
    """A request refused with a status, kind and message."""

    def __init__(self, status: int, kind: str, detail: str, retry_after: int | None = None) -> None:
        super().__init__(detail)
        self.status, self.kind, self.detail, self.retry_after = status, kind, detail, retry_after


_LOCATE_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["image"],
                "properties": {
                    "image": {"type": "string", "format": "binary"},
                    "method": {"type": "string", "maxLength": MAX_FIELD_CHARS},
                    "focal": {"type": "number"},
                },
            }
        }
    },
}


def create_app(service: LocalizationService, *, started: bool = False) -> FastAPI:
    """The FastAPI application serving ``service`` (whose pool is started here unless
    ``started``)."""
    options = service.options

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        if not started:
            await service.start()
        try:
            yield
        finally:
            await service.close()

    app = FastAPI(
        title="visloc",
        summary="Where am I? One image in, a place and a pose out.",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )

    def authorize(request: Request) -> None:
        headers = request.headers
        if not origin_allowed(headers.get("origin"), headers.get("host"), options.cors_origin):
            raise Refused(403, "OriginNotAllowed", "this origin may not call the service")
        client = request.client.host if request.client else "?"
        if options.api_keys is not None:
            sent = key_from_headers(headers.get("authorization"), headers.get("x-api-key"))
            key_id = options.api_keys.identify(sent or request.query_params.get("key"))
            if key_id is None:
                raise Refused(401, "Unauthorized", "an API key is needed (Authorization: Bearer)")
            request.scope.setdefault("state", {})["key_id"] = key_id
            client = key_id
        wait = service.limiter.acquire(client)
        if wait > 0:
            service.metrics.errors.labels("rate_limited").inc()
            raise Refused(429, "RateLimited", "too many requests", math.ceil(wait))

    guarded = [Depends(authorize)]

    @app.exception_handler(Refused)
    async def refused(_request: Request, exc: Refused) -> JSONResponse:
        return error(exc.status, exc.kind, exc.detail, exc.retry_after)

    @app.exception_handler(VislocError)
    async def visloc_error(_request: Request, exc: VislocError) -> JSONResponse:
        return error(exc.http_status, type(exc).__name__, str(exc))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        kind = {404: "NotFound", 405: "MethodNotAllowed"}.get(exc.status_code, "BadRequest")
        return error(exc.status_code, kind, str(exc.detail))

    @app.exception_handler(BodyTooLarge)
    async def too_large(_request: Request, _exc: BodyTooLarge) -> JSONResponse:
        limit = options.max_upload_bytes / 2**20
        return error(413, "UploadTooLarge", f"uploads up to {limit:.0f} MiB are accepted")

    @app.exception_handler(BodyStalled)
    async def stalled(_request: Request, _exc: BodyStalled) -> JSONResponse:
        return error(408, "RequestTimeout", "the request body stalled")

    @app.exception_handler(Exception)
    async def internal_error(_request: Request, exc: Exception) -> JSONResponse:
        # A bug, not the client's fault: still JSON, and the traceback on stderr.
        traceback.print_exception(exc, file=sys.stderr)
        return error(500, "InternalError", f"{type(exc).__name__} (see the server log)")

    @app.exception_handler(RequestValidationError)
    async def bad_request(_request: Request, exc: RequestValidationError) -> JSONResponse:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg', '')}"
            for e in exc.errors()
        )
        return error(422, "RequestValidationError", problems or "malformed request")

    @app.get("/health", summary="The map served and the state of the worker pool.")
    def health() -> dict[str, Any]:
        info = service.map_data.info
        return {
            "status": "ok",
            "map": info.name,
            "images": len(service.map_data.images),
            "places": len(service.map_data.places),
            "default_method": service.default_method,
            "pool": service.pool.snapshot(),
        }

    @app.post(
        "/locate",
        dependencies=guarded,
        summary="Locate one image: the place, the matched view and, with 3-D, the camera pose.",
        openapi_extra={"requestBody": _LOCATE_BODY},
    )
    async def locate(request: Request) -> Response:
        image, method, focal = await _read_locate_form(request, options.max_upload_bytes)
        return await service.locate(image, method or service.default_method, focal)

    @app.get("/map.json", dependencies=guarded, summary="The map's top view, as drawn by the page.")
    def map_json() -> dict[str, Any]:
        return service.top_view

    @app.get(
        "/views/{image_id}",
        dependencies=guarded,
        summary="A thumbnail (JPEG) of a map image.",
        response_class=Response,
    )
    def view(image_id: int) -> Response:
        if not 0 <= image_id < 2**62:
            raise Refused(404, "NotFound", "no such view")
        return Response(thumbnail(service.map_data, image_id), media_type="image/jpeg")

    @app.get("/metrics", dependencies=guarded, summary="Prometheus metrics.")
    def metrics() -> Response:
        return Response(
            service.metrics.render(service.pool.snapshot()),
            media_type="text/plain; version=0.0.4",
        )

    @app.get("/", dependencies=guarded, response_class=HTMLResponse, summary="The page.")
    def page() -> str:
        return PAGE.replace("{title}", html.escape(f"visloc: {service.map_data.info.name}"))

    if options.docs:

        @app.get("/openapi.json", dependencies=guarded, include_in_schema=False)
        def openapi() -> dict[str, Any]:
            return app.openapi()

        @app.get(
            "/docs", dependencies=guarded, response_class=HTMLResponse, include_in_schema=False
        )
        def docs() -> str:
            return api_docs(app.openapi())

    if options.cors_origin:
        from starlette.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware,
            allow_origins=[options.cors_origin],
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "X-API-Key", "X-Request-ID"],
            expose_headers=["X-Request-ID", "Retry-After"],
        )
    return app


async def _read_locate_form(
    request: Request, max_bytes: int
) -> tuple[bytes, str | None, float | None]:
    """The one image, the method and the focal length of a /locate form, each checked."""
    content_type = request.headers.get("content-type", "")
    if not content_type.startswith("multipart/form-data"):
        raise Refused(415, "UnsupportedMediaType", "send a multipart/form-data form with 'image'")
    try:
        form = await request.form(max_files=1, max_fields=len(FIELDS), max_part_size=1024)
    except (StarletteHTTPException, ValueError, KeyError, UnicodeDecodeError) as exc:
        refused = request.scope.get("state", {}).get("body_refused")
        if refused == "too_large":
            raise Refused(
                413, "UploadTooLarge", f"uploads up to {max_bytes / 2**20:.0f} MiB"
            ) from exc
        if refused == "stalled":
            raise Refused(408, "RequestTimeout", "the request body stalled") from exc
        raise Refused(400, "BadForm", str(getattr(exc, "detail", exc))) from exc
    unknown = sorted(set(form.keys()) - set(FIELDS))
    if unknown:
        raise Refused(422, "UnknownField", f"unknown form field {unknown[0][:40]!r}: use {FIELDS}")
    for name in FIELDS:
        if len(form.getlist(name)) > 1:
            raise Refused(422, "RepeatedField", f"send one {name!r} field, not several")
    upload = form.get("image")
    if not isinstance(upload, UploadFile):
        raise Refused(422, "RequestValidationError", "image: a file part named 'image' is needed")
    image = await upload.read(max_bytes + 1)
    if len(image) > max_bytes:
        raise Refused(413, "UploadTooLarge", f"uploads up to {max_bytes / 2**20:.0f} MiB")
    method = _text_field(form.get("method"), "method")
    if method is not None and method not in methods():
        known = ", ".join(methods())
        raise Refused(422, "OptionError", f"unknown method {method[:40]!r}: choose one of {known}")
    focal_text = _text_field(form.get("focal"), "focal")
    focal = None
    if focal_text is not None:
        try:
            focal = float(focal_text)
        except ValueError as exc:
            raise Refused(422, "OptionError", "focal: a number of pixels is needed") from exc
        check_focal(focal, "focal")  # the CLI's check: finite, within FOCAL_RANGE (422)
    return image, method, focal


def _text_field(value: Any, name: str) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str):
        raise Refused(422, "RequestValidationError", f"{name}: a text field is needed, not a file")
    if len(value) > MAX_FIELD_CHARS:
        raise Refused(422, "OptionError", f"{name}: at most {MAX_FIELD_CHARS} characters")
    value = value.strip()
    return value or None


def api_docs(schema: dict[str, Any]) -> str:
    """The API as one self-contained HTML page (no scripts, no external assets)."""
    rows = []
    for path, operations in schema.get("paths", {}).items():
        for verb, operation in operations.items():
            body = operation.get("requestBody", {}).get("content", {})
            fields = ""
            for kind, content in body.items():
                properties = content.get("schema", {}).get("properties", {})
                described = ", ".join(
                    f"{name} ({spec.get('format') or spec.get('type', '')})"
                    for name, spec in properties.items()
                )
                fields = f"{kind}: {described}"
            rows.append(
                "<tr><td><code>{}</code></td><td><code>{}</code></td><td>{}</td><td>{}</td></tr>".format(
                    html.escape(verb.upper()),
                    html.escape(path),
                    html.escape(operation.get("summary", "")),
                    html.escape(fields),
                )
            )
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'><title>visloc API</title>"
        "<style>body{font-family:system-ui,sans-serif;margin:2rem}td{padding:.3rem .8rem;"
        "border-bottom:1px solid #ddd;vertical-align:top}</style></head><body>"
        '<h1>visloc API</h1><p>Errors are JSON <code>{"error", "detail"}</code> with a 4xx '
        "status, or 503/504 with <code>Retry-After</code>. The OpenAPI schema is at "
        "<a href='/openapi.json'>/openapi.json</a>.</p><table><tr><th>verb</th><th>path</th>"
        "<th>what</th><th>body</th></tr>" + "".join(rows) + "</table></body></html>"
    )
