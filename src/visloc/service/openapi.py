"""The OpenAPI document as the service answers: one JSON error schema for every refusal, each
route's refusals listed by status (with ``Retry-After`` where one is sent), and the text
routes' media types. FastAPI's own schema is the start; what it cannot know is added here."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

#: The one error every refusal carries (``visloc.service.refusals.error``).
ERROR_SCHEMA = {
    "type": "object",
    "required": ["error", "detail"],
    "properties": {
        "error": {"type": "string", "description": "What kind of refusal."},
        "detail": {"type": "string", "description": "Why, in words (at most 300 characters)."},
    },
}

#: What each status means for a client.
STATUS_TEXT = {
    "400": "Malformed request or form.",
    "401": "An API key is needed.",
    "403": "This origin may not call the service.",
    "404": "No such session, view or file.",
    "408": "The request headers or body came too slowly.",
    "409": "The map cannot serve this (another method's index, frames out of order).",
    "413": "The upload is larger than the service accepts.",
    "415": "Not a multipart/form-data form.",
    "422": "A field, parameter or image that cannot be used.",
    "429": "Too many requests, or sessions, from this client.",
    "503": "Busy, restarting, out of room or the database away: try again (Retry-After).",
    "504": "The query ran past its deadline.",
}
RETRY_AFTER = {"429", "503", "504"}

#: Refusals any route may meet on the wire (a malformed request, slow headers, no room).
ANY_ROUTE = ("400", "408", "503")
#: Refusals of the routes behind the access check.
GUARDED = ("401", "403", "429")
UPLOAD = ("404", "409", "413", "415", "422", "504")
#: Each operation's refusals beside those above, by (method, path).
ROUTE_REFUSALS: dict[tuple[str, str], tuple[str, ...]] = {
    ("post", "/locate"): UPLOAD,
    ("post", "/sessions"): ("422",),
    ("post", "/sessions/{session_id}/frames"): UPLOAD,
    ("delete", "/sessions/{session_id}"): ("404", "422"),
    ("get", "/views/{image_id}"): ("404", "422"),
}
#: Routes answered without a key.
OPEN_ROUTES = {("get", "/health"), ("get", "/")}
#: Routes whose answer is not JSON: their media type.
MEDIA_TYPES = {
    ("get", "/metrics"): "text/plain",
    ("get", "/views/{image_id}"): "image/jpeg",
    ("get", "/"): "text/html",
}


def _refusal(status: str) -> dict[str, Any]:
    response: dict[str, Any] = {
        "description": STATUS_TEXT[status],
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}},
    }
    if status in RETRY_AFTER:
        response["headers"] = {
            "Retry-After": {
                "description": "Seconds to wait before asking again.",
                "schema": {"type": "integer"},
            }
        }
    return response


def service_openapi(app: FastAPI) -> dict[str, Any]:
    """The service's OpenAPI document (made once, then kept on the app)."""
    if app.openapi_schema is not None:
        return app.openapi_schema
    schema = get_openapi(
        title=app.title, version=app.version, summary=app.summary, routes=app.routes
    )
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for fastapi_own in ("HTTPValidationError", "ValidationError"):
        components.pop(fastapi_own, None)
    components["Error"] = ERROR_SCHEMA
    for path, operations in schema.get("paths", {}).items():
        for verb, operation in operations.items():
            key = (verb, path)
            responses = operation.setdefault("responses", {})
            responses.pop("422", None)  # FastAPI's validation error: ours is the Error schema
            statuses = {*ANY_ROUTE, *ROUTE_REFUSALS.get(key, ())}
            if key not in OPEN_ROUTES:
                statuses |= set(GUARDED)
            for status in sorted(statuses):
                responses[status] = _refusal(status)
            if key in MEDIA_TYPES:
                ok = responses.setdefault("200", {"description": "OK"})
                ok["content"] = {MEDIA_TYPES[key]: {"schema": {"type": "string"}}}
    app.openapi_schema = schema
    return schema
