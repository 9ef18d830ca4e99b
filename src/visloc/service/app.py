"""The HTTP service: a thin layer over the Localizer the CLI calls.

* ``POST /locate`` — multipart form: ``image`` (the file), optional ``method`` and ``focal``
  (pixels) — answers the Localization as JSON (``insufficient_features`` is an answer, 200).
* ``GET /health`` — the loaded map and the methods it can serve.
* ``GET /`` — a page to try it from a browser or a phone.

Bad requests get a 4xx JSON body ``{"error": kind, "detail": message}``: an unreadable or
oversized image, an unknown method or option, a method the map was not built for. The map is
read once at start-up; each method's localizer is prepared on first use and answers one query
at a time (localizers keep lazily built indexes).
"""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

from fastapi import FastAPI, File, Form, Request, UploadFile
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse

from visloc.errors import VislocError
from visloc.io.images import decode_query
from visloc.methods import Localizer, configure
from visloc.store import MapData, MapStore

#: Uploads larger than this are refused (413) before decoding.
MAX_UPLOAD_BYTES = 32 * 1024 * 1024


class LocalizationService:
    """One map in memory and a prepared localizer per method used."""

    def __init__(
        self, db: str, map_name: str | None, method: str, overrides: list[str] | None = None
    ) -> None:
        with MapStore.open(db) as store:
            self.map_data: MapData = store.load_map(map_name)
        self.default_method = method
        self.overrides = overrides or []
        configure(method, self.overrides)  # refuse a bad default before serving
        self._localizers: dict[str, tuple[Localizer, threading.Lock]] = {}
        self._guard = threading.Lock()

    def _localizer(self, method: str) -> tuple[Localizer, threading.Lock]:
        with self._guard:
            if method not in self._localizers:
                localizer = configure(method, self.overrides).create()
                localizer.prepare(self.map_data)
                self._localizers[method] = (localizer, threading.Lock())
            return self._localizers[method]

    def locate(self, data: bytes, method: str | None, focal: float | None) -> dict[str, Any]:
        """Decode, locate, and the answer as JSON types."""
        localizer, lock = self._localizer(method or self.default_method)
        rgb, camera = decode_query(
            data, name="upload", max_pixels=localizer.settings.image.max_pixels, focal=focal
        )
        with lock:
            return localizer.locate(rgb, camera).to_dict()

    def close(self) -> None:
        """Release every localizer's workers."""
        for localizer, _ in self._localizers.values():
            localizer.close()


def _error(status: int, kind: str, detail: str) -> JSONResponse:
    return JSONResponse(status_code=status, content={"error": kind, "detail": detail})


def create_app(service: LocalizationService) -> FastAPI:
    """The FastAPI application serving ``service``."""

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        service.close()

    app = FastAPI(
        title="visloc",
        summary="Where am I? One image in, a place and a pose out.",
        lifespan=lifespan,
    )

    @app.exception_handler(VislocError)
    async def visloc_error(_request: Request, exc: VislocError) -> JSONResponse:
        return _error(exc.http_status, type(exc).__name__, str(exc))

    @app.exception_handler(RequestValidationError)
    async def bad_request(_request: Request, exc: RequestValidationError) -> JSONResponse:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg', '')}"
            for e in exc.errors()
        )
        return _error(422, "RequestValidationError", problems or "malformed request")

    @app.get("/health")
    def health() -> dict[str, Any]:
        info = service.map_data.info
        return {
            "status": "ok",
            "map": info.name,
            "images": len(service.map_data.images),
            "places": len(service.map_data.places),
            "default_method": service.default_method,
        }

    @app.post("/locate")
    async def locate(
        image: Annotated[UploadFile, File(description="The query image (JPEG, PNG, ...).")],
        method: Annotated[str | None, Form()] = None,
        focal: Annotated[float | None, Form()] = None,
    ) -> Any:
        data = await image.read(MAX_UPLOAD_BYTES + 1)
        if len(data) > MAX_UPLOAD_BYTES:
            return _error(
                413, "UploadTooLarge", f"images up to {MAX_UPLOAD_BYTES // 2**20} MiB are accepted"
            )
        return await run_in_threadpool(service.locate, data, method, focal)

    @app.get("/", response_class=HTMLResponse)
    def page() -> str:
        return _PAGE.replace("{map}", service.map_data.info.name)

    return app


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">
<title>visloc</title>
<style>body{font-family:system-ui,sans-serif;max-width:40rem;margin:2rem auto;padding:0 1rem}
pre{background:#f4f4f4;padding:1rem;overflow:auto}</style></head>
<body><h1>visloc: where am I?</h1>
<p>Map <b>{map}</b>. Take or choose a photo; the answer is the place, the matched view and,
where the map has 3-D points, the camera pose.</p>
<form id="f"><input type="file" name="image" accept="image/*" capture="environment" required>
<button>Locate</button></form><pre id="out"></pre>
<script>
document.getElementById('f').onsubmit = async (e) => {
  e.preventDefault();
  const out = document.getElementById('out');
  out.textContent = 'locating...';
  const answer = await fetch('/locate', {method: 'POST', body: new FormData(e.target)});
  out.textContent = JSON.stringify(await answer.json(), null, 2);
};
</script></body></html>
"""
