"""Running the service: the application assembled (routes, error handlers, CORS), the socket
bound first (a port in use is a clear error), the workers started, then uvicorn with the
connection limits of :mod:`visloc.service.wire` and the request limits of
:mod:`visloc.service.limits`."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from starlette.middleware.cors import CORSMiddleware

from visloc.errors import ServiceError
from visloc.service.app import LocalizationService
from visloc.service.limits import RequestGuard
from visloc.service.openapi import service_openapi
from visloc.service.refusals import add_error_handlers
from visloc.service.routes import add_routes
from visloc.service.wire import guarded_protocol

#: Room for the multipart framing and the text fields around the image.
FORM_OVERHEAD_BYTES = 64 * 1024
#: Request line plus headers, at most (h11's limit on an incomplete event).
MAX_HEADER_BYTES = 16 * 1024


def bind(host: str, port: int) -> socket.socket:
    """A listening socket, or a ServiceError naming why there cannot be one."""
    try:
        return socket.create_server((host, port), backlog=2048)
    except OSError as exc:
        raise ServiceError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc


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
    add_error_handlers(app, options.max_upload_bytes)
    add_routes(app, service)
    # FastAPI's way to give a schema of one's own: the refusals as the service sends them.
    app.openapi = lambda: service_openapi(app)  # type: ignore[method-assign]
    if options.cors_origin:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=[options.cors_origin],
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "X-API-Key", "X-Request-ID"],
            expose_headers=["X-Request-ID", "Retry-After"],
        )
    return app


def guarded_app(service: LocalizationService) -> RequestGuard:
    """The application with request ids, body limits and the access log around it."""
    options = service.options
    return RequestGuard(
        create_app(service, started=True),
        max_body=options.max_upload_bytes + FORM_OVERHEAD_BYTES,
        body_timeout_s=options.stall_timeout_s,
        allowed_hosts=options.host_names,
        on_done=service.metrics.request_done,
    )


async def serve_async(service: LocalizationService, sock: socket.socket) -> None:
    """Start the workers, then serve on ``sock`` until interrupted."""
    import uvicorn

    await service.start()
    config = uvicorn.Config(
        guarded_app(service),
        http=guarded_protocol(service.options.wire),
        log_level="warning",
        access_log=False,
        timeout_keep_alive=5,
        h11_max_incomplete_event_size=MAX_HEADER_BYTES,
        lifespan="on",
        ssl_certfile=service.options.tls_cert,
        ssl_keyfile=service.options.tls_key,
    )
    await uvicorn.Server(config).serve(sockets=[sock])


def run(service: LocalizationService, sock: socket.socket) -> None:
    """Serve on a bound socket until interrupted (Ctrl-C stops the workers too)."""
    try:
        asyncio.run(serve_async(service, sock))
    finally:
        sock.close()
