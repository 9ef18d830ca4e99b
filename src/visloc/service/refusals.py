"""Every refusal is the same JSON ``{"error": kind, "detail": message}``: the helper that makes
it, the exception routes raise, and the handlers that turn every other exception into one."""

from __future__ import annotations

import sys
import traceback
from collections.abc import Mapping

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from visloc.errors import VislocError
from visloc.service.limits import BodyStalled, BodyTooLarge

#: What the access log records for a request whose client left before the answer (nginx's).
CLIENT_GONE = 499
#: Refusals after which the rest of the request is not read: the connection closes.
_CLOSING = (408, 413)


def error(
    status: int,
    kind: str,
    detail: str,
    retry_after: int | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """The JSON error every refusal uses (details truncated: nothing is echoed at length)."""
    sent = dict(headers or {})
    if retry_after is not None:
        sent["Retry-After"] = str(retry_after)
    if status in _CLOSING:
        sent["Connection"] = "close"
    return JSONResponse(
        status_code=status, content={"error": kind, "detail": detail[:300]}, headers=sent or None
    )


class Refused(Exception):  # noqa: N818 - an HTTP refusal, carried to one handler
    """A request refused with a status, kind and message."""

    def __init__(self, status: int, kind: str, detail: str, retry_after: int | None = None) -> None:
        super().__init__(detail)
        self.status, self.kind, self.detail, self.retry_after = status, kind, detail, retry_after


_HTTP_KINDS = {404: "NotFound", 405: "MethodNotAllowed"}


def add_error_handlers(app: FastAPI, max_upload_bytes: int) -> None:
    """Turn every exception a route can raise into the JSON error (a bug into a 500 with its
    traceback on stderr, never an HTML page)."""

    @app.exception_handler(Refused)
    async def refused(_request: Request, exc: Refused) -> JSONResponse:
        return error(exc.status, exc.kind, exc.detail, exc.retry_after)

    @app.exception_handler(VislocError)
    async def visloc_error(_request: Request, exc: VislocError) -> JSONResponse:
        return error(exc.http_status, type(exc).__name__, str(exc))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # A 405 keeps the Allow header Starlette's router puts on it.
        kind = _HTTP_KINDS.get(exc.status_code, "BadRequest")
        return error(exc.status_code, kind, str(exc.detail), headers=exc.headers)

    @app.exception_handler(BodyTooLarge)
    async def too_large(_request: Request, _exc: BodyTooLarge) -> JSONResponse:
        limit = max_upload_bytes / 2**20
        return error(413, "UploadTooLarge", f"uploads up to {limit:.0f} MiB are accepted")

    @app.exception_handler(BodyStalled)
    async def stalled(_request: Request, _exc: BodyStalled) -> JSONResponse:
        return error(408, "RequestTimeout", "the request body stalled")

    @app.exception_handler(ClientDisconnect)
    async def client_gone(_request: Request, _exc: ClientDisconnect) -> JSONResponse:
        # Nobody reads this answer; the access log records the status.
        return error(CLIENT_GONE, "ClientDisconnected", "the client left before the answer")

    @app.exception_handler(RequestValidationError)
    async def bad_request(_request: Request, exc: RequestValidationError) -> JSONResponse:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg', '')}"
            for e in exc.errors()
        )
        return error(422, "RequestValidationError", problems or "malformed request")

    @app.exception_handler(Exception)
    async def internal_error(_request: Request, exc: Exception) -> JSONResponse:
        # A bug, not the client's fault: still JSON, and the traceback on stderr.
        traceback.print_exception(exc, file=sys.stderr)
        return error(500, "InternalError", f"{type(exc).__name__} (see the server log)")
