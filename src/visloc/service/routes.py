"""The service's routes, and the check every guarded route runs first: the browser origin,
the rate limit per client address for requests without a valid key (so an unauthenticated
flood costs little and is refused with 429 too), the key, and the rate limit per key."""

from __future__ import annotations

import html
import math
import secrets
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Path, Request
from fastapi.responses import HTMLResponse, Response

from visloc.service.apidocs import api_docs
from visloc.service.app import LocalizationService
from visloc.service.form import (
    FRAME_BODY,
    LOCATE_BODY,
    LOCATE_RESPONSES,
    read_frame_form,
    read_locate_form,
)
from visloc.service.page import PAGE
from visloc.service.refusals import Refused
from visloc.service.security import key_from_headers, origin_allowed
from visloc.service.sessions import SESSION_ID
from visloc.service.topview import thumbnail

#: A view id in a path: decimal ASCII digits only (no sign, space or other scripts' digits).
VIEW_ID = r"^[0-9]{1,18}$"


#: A new session's id is where its frames go, and what closes it: links for stateful
#: clients (and fuzzers).
SESSION_RESPONSES = {
    "201": {
        "description": "The session's id, its idle TTL and the size of its state.",
        "links": {
            name: {"operationId": op, "parameters": {"session_id": "$response.body#/session"}}
            for name, op in (("SendFrame", "track_frame"), ("Close", "close_session"))
        },
    }
}


def html_page(body: str, nonce: str) -> HTMLResponse:
    """An HTML page whose only script and style are those carrying ``nonce``, that no other
    site may frame, and that sends no referrer."""
    policy = (
        "default-src 'none'; "
        f"script-src 'nonce-{nonce}'; style-src 'nonce-{nonce}'; "
        "img-src 'self' blob:; connect-src 'self'; "
        "base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
    )
    headers = {
        "Content-Security-Policy": policy,
        "X-Frame-Options": "DENY",
        "Referrer-Policy": "no-referrer",
        "Cache-Control": "no-store",
    }
    return HTMLResponse(body, headers=headers)


def access_check(service: LocalizationService) -> Callable[[Request], None]:
    """The dependency guarded routes run: origin, then key and rate limits."""
    options = service.options

    def authorize(request: Request) -> None:
        headers = request.headers
        own = origin_allowed(
            headers.get("origin"),
            options.own_origins,
            options.cors_origin,
            scheme=request.url.scheme,
            host=headers.get("host"),
        )
        if not own:
            raise Refused(403, "OriginNotAllowed", "this origin may not call the service")
        client = "address:" + (request.client.host if request.client else "?")
        if options.api_keys is not None:
            sent = key_from_headers(headers.get("authorization"), headers.get("x-api-key"))
            key_id = options.api_keys.identify(sent)
            if key_id is None:
                _limit(service, service.auth_limiter, client)
                raise Refused(401, "Unauthorized", "an API key is needed (Authorization: Bearer)")
            request.scope.setdefault("state", {})["key_id"] = key_id
            client = key_id
        _limit(service, service.limiter, client)
        request.scope.setdefault("state", {})["owner"] = client

    return authorize


def owner_of(request: Request) -> str:
    """Who a guarded request comes from: its API key's id, or its client address."""
    return str(request.scope.get("state", {}).get("owner", "?"))


def _limit(service: LocalizationService, limiter: Any, client: str) -> None:
    wait = limiter.acquire(client)
    if wait > 0:
        service.metrics.errors.labels("rate_limited").inc()
        raise Refused(429, "RateLimited", "too many requests", math.ceil(wait))


def add_routes(app: FastAPI, service: LocalizationService) -> None:
    """Every route of the service on ``app``: a room per kind (a new route goes with its kind,
    behind ``guarded`` unless a browser must reach it without a key)."""
    guarded = [Depends(access_check(service))]
    _query_routes(app, service, guarded)
    _session_routes(app, service, guarded)
    _map_routes(app, service, guarded)
    _page_routes(app, service, guarded)


def _query_routes(app: FastAPI, service: LocalizationService, guarded: list[Any]) -> None:
    """``/health`` and ``/locate``."""
    options = service.options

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
        openapi_extra={"requestBody": LOCATE_BODY, "responses": LOCATE_RESPONSES},
    )
    async def locate(request: Request) -> Response:
        image, method, focal = await read_locate_form(request, options.max_upload_bytes)
        return await service.locate(image, method or service.default_method, focal)


def _session_routes(app: FastAPI, service: LocalizationService, guarded: list[Any]) -> None:
    """Tracking sessions: open, a frame, close."""
    options = service.options

    @app.post(
        "/sessions",
        dependencies=guarded,
        status_code=201,
        summary="Open a tracking session: the frames sent to it are tracked as one stream.",
        operation_id="open_session",
        openapi_extra={"responses": SESSION_RESPONSES},
    )
    def open_session(request: Request) -> Response:
        return service.open_session(owner_of(request))

    @app.post(
        "/sessions/{session_id}/frames",
        dependencies=guarded,
        summary="One frame of a session's stream: its answer from the belief so far.",
        operation_id="track_frame",
        openapi_extra={"requestBody": FRAME_BODY},
    )
    async def frame(
        request: Request, session_id: Annotated[str, Path(pattern=SESSION_ID)]
    ) -> Response:
        form = await read_frame_form(request, options.max_upload_bytes)
        return await service.track(session_id, owner_of(request), form)

    @app.delete(
        "/sessions/{session_id}",
        dependencies=guarded,
        status_code=204,
        summary="Close a tracking session.",
        response_class=Response,
        operation_id="close_session",
    )
    def close_session(
        request: Request, session_id: Annotated[str, Path(pattern=SESSION_ID)]
    ) -> Response:
        service.close_session(session_id, owner_of(request))
        return Response(status_code=204)


def _map_routes(app: FastAPI, service: LocalizationService, guarded: list[Any]) -> None:
    """The map's top view, its thumbnails and the service's metrics."""

    @app.get("/map.json", dependencies=guarded, summary="The map's top view, as drawn by the page.")
    def map_json() -> dict[str, Any]:
        return service.top_view

    @app.get(
        "/views/{image_id}",
        dependencies=guarded,
        summary="A thumbnail (JPEG) of a map image.",
        response_class=Response,
    )
    def view(image_id: Annotated[str, Path(pattern=VIEW_ID)]) -> Response:
        # A str with a pattern, not an int: int("\n9") and int("٩") are 9 too.
        return Response(thumbnail(service.map_data, int(image_id)), media_type="image/jpeg")

    @app.get("/metrics", dependencies=guarded, summary="Prometheus metrics.")
    def metrics() -> Response:
        service.metrics.sessions.set(len(service.sessions))
        return Response(
            service.metrics.render(service.pool.snapshot()),
            media_type="text/plain; version=0.0.4",
        )


def _page_routes(app: FastAPI, service: LocalizationService, guarded: list[Any]) -> None:
    """The page, and the API documents where ``docs`` is on."""
    options = service.options

    # The page holds no map data (it asks for the key when the service has keys), so a
    # browser can open it without one; everything it then loads is guarded.
    @app.get("/", response_class=HTMLResponse, summary="The page.")
    def page() -> HTMLResponse:
        name = "" if options.api_keys is not None else f": {service.map_data.info.name}"
        nonce = secrets.token_urlsafe(16)
        title = html.escape(f"visloc{name}")
        return html_page(PAGE.replace("{nonce}", nonce).replace("{title}", title), nonce)

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> Response:
        return Response(status_code=204)  # no icon; browsers stop asking

    if options.docs:

        @app.get("/openapi.json", dependencies=guarded, include_in_schema=False)
        def openapi() -> dict[str, Any]:
            return app.openapi()

        @app.get(
            "/docs", dependencies=guarded, response_class=HTMLResponse, include_in_schema=False
        )
        def docs() -> HTMLResponse:
            nonce = secrets.token_urlsafe(16)
            return html_page(api_docs(app.openapi(), nonce), nonce)
