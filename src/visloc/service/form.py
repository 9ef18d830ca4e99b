"""The ``/locate`` form: one ``image`` part, optional ``method`` and ``focal``, each checked
before anything is decoded."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from fastapi import Request
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from visloc.io.images import FOCAL_RANGE, check_focal
from visloc.methods import methods
from visloc.service.limits import BodyStalled, BodyTooLarge
from visloc.service.refusals import Refused
from visloc.tracking.tracker import MAX_ODOMETRY_M

#: The form fields /locate accepts, and the longest value of a text field.
FIELDS = ("image", "method", "focal")
MAX_FIELD_CHARS = 64
#: A decimal number as people write it, in ASCII digits only: Python's float() would also take
#: "1_000", "١٢٣" (Arabic-Indic digits) and "infinity".
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)


def form_body(fields: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The OpenAPI request body of a multipart form: a required ``image`` file and ``fields``."""
    properties = {"image": {"type": "string", "format": "binary"}, **fields}
    schema = {
        "type": "object",
        "required": ["image"],
        "properties": properties,
        "additionalProperties": False,  # an unknown field is refused (422 UnknownField)
    }
    return {"required": True, "content": {"multipart/form-data": {"schema": schema}}}


#: A focal length as the service takes it (pixels of the image as sent).
FOCAL_FIELD = {"type": "number", "minimum": FOCAL_RANGE[0], "maximum": FOCAL_RANGE[1]}
LOCATE_BODY = form_body(
    {"method": {"type": "string", "enum": list(methods())}, "focal": FOCAL_FIELD}
)


#: The answer's matched view is a thumbnail to fetch: a link for stateful clients (and fuzzers).
LOCATE_RESPONSES = {
    "200": {
        "description": "The Localization (visloc.localization/2).",
        "links": {
            "ViewThumbnail": {
                "operationId": "view_views__image_id__get",
                "parameters": {"image_id": "$response.body#/view/image_id"},
            }
        },
    }
}


def parse_number(text: str, name: str) -> float:
    """A decimal number typed by a client (``nan`` stays possible, for the range check to
    refuse); anything else is a 422 naming the field."""
    if _NUMBER.fullmatch(text) is None and text.lower() not in ("nan", "+nan", "-nan"):
        raise Refused(422, "OptionError", f"{name}: a number like 1400 or 1.4e3 is needed")
    return float(text)


async def read_image_form(
    request: Request, max_bytes: int, fields: tuple[str, ...]
) -> tuple[bytes, Any]:
    """The one ``image`` part of a multipart form whose fields are ``fields`` (each at most
    once, nothing else), and the form for its other fields."""
    content_type = request.headers.get("content-type", "")
    if not content_type.startswith("multipart/form-data"):
        raise Refused(415, "UnsupportedMediaType", "send a multipart/form-data form with 'image'")
    try:
        form = await request.form(max_files=1, max_fields=len(fields), max_part_size=1024)
    except (BodyTooLarge, BodyStalled, ClientDisconnect):
        raise
    except (StarletteHTTPException, ValueError, KeyError, UnicodeDecodeError) as exc:
        refused = request.scope.get("state", {}).get("body_refused")
        if refused == "too_large":
            raise BodyTooLarge() from exc
        if refused == "stalled":
            raise BodyStalled() from exc
        raise Refused(400, "BadForm", str(getattr(exc, "detail", exc))) from exc
    unknown = sorted(set(form.keys()) - set(fields))
    if unknown:
        raise Refused(422, "UnknownField", f"unknown form field {unknown[0][:40]!r}: use {fields}")
    for name in fields:
        if len(form.getlist(name)) > 1:
            raise Refused(422, "RepeatedField", f"send one {name!r} field, not several")
    upload = form.get("image")
    if not isinstance(upload, UploadFile):
        raise Refused(422, "RequestValidationError", "image: a file part named 'image' is needed")
    image = await upload.read(max_bytes + 1)
    if len(image) > max_bytes:
        raise BodyTooLarge()
    return image, form


def focal_field(form: Any) -> float | None:
    """The form's ``focal``, checked as the CLI checks it (finite, within FOCAL_RANGE)."""
    focal_text = text_field(form.get("focal"), "focal")
    if focal_text is None:
        return None
    focal = parse_number(focal_text, "focal")
    check_focal(focal, "focal")
    return focal


async def read_locate_form(
    request: Request, max_bytes: int
) -> tuple[bytes, str | None, float | None]:
    """The one image, the method and the focal length of a /locate form, each checked."""
    image, form = await read_image_form(request, max_bytes, FIELDS)
    method = text_field(form.get("method"), "method")
    if method is not None and method not in methods():
        known = ", ".join(methods())
        raise Refused(422, "OptionError", f"unknown method {method[:40]!r}: choose one of {known}")
    return image, method, focal_field(form)


#: The form of a session's frame: the image, its time (seconds, increasing), focal length
#: and odometry (metres moved since the previous frame).
FRAME_FIELDS = ("image", "timestamp", "focal", "odometry")
FRAME_BODY = form_body(
    {
        "timestamp": {"type": "number"},
        "focal": FOCAL_FIELD,
        "odometry": {"type": "number", "minimum": 0, "maximum": MAX_ODOMETRY_M},
    }
)


@dataclass(frozen=True)
class FrameForm:
    """A ``/sessions/{id}/frames`` form, checked."""

    image: bytes
    timestamp: float | None
    focal: float | None
    odometry: float | None


async def read_frame_form(request: Request, max_bytes: int) -> FrameForm:
    """The image, timestamp, focal length and odometry of a ``/sessions/{id}/frames`` form
    (the numbers finite; the tracker checks odometry's range)."""
    image, form = await read_image_form(request, max_bytes, FRAME_FIELDS)
    numbers = {}
    for name in ("timestamp", "odometry"):
        text = text_field(form.get(name), name)
        value = None if text is None else parse_number(text, name)
        if value is not None and not math.isfinite(value):
            raise Refused(422, "OptionError", f"{name}: a finite number is needed")
        numbers[name] = value
    return FrameForm(image, numbers["timestamp"], focal_field(form), numbers["odometry"])


def text_field(value: Any, name: str) -> str | None:
    """A text field's value, stripped (None when absent), at most MAX_FIELD_CHARS; a blank
    one is refused (leave a field out for its default: an empty number is no number)."""
    if value is None:
        return None
    if not isinstance(value, str):
        raise Refused(422, "RequestValidationError", f"{name}: a text field is needed, not a file")
    if len(value) > MAX_FIELD_CHARS:
        raise Refused(422, "OptionError", f"{name}: at most {MAX_FIELD_CHARS} characters")
    value = value.strip()
    if not value:
        raise Refused(422, "OptionError", f"{name}: empty (leave the field out for its default)")
    return value
