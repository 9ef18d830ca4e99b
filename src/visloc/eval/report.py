"""A self-contained HTML report: tables and PNGs embedded as data URIs, plus a JSON twin."""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Thumbnail:
    """A table cell showing an image, embedded in the page (a small JPEG)."""

    jpeg: bytes
    alt: str

    @classmethod
    def of(cls, path: str | Path, side: int = 120) -> Thumbnail | None:
        """The image at ``path`` at most ``side`` pixels wide or high (None if unreadable)."""
        import cv2

        from visloc.errors import VislocError
        from visloc.io.images import load_image

        try:
            rgb = load_image(path)
        except VislocError:
            return None
        scale = side / max(rgb.shape[:2])
        small = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
        return cls(data.tobytes(), Path(path).name) if ok else None

    def html(self) -> str:
        """The <img> element."""
        data = base64.b64encode(self.jpeg).decode("ascii")
        return (
            f'<img class="thumb" src="data:image/jpeg;base64,{data}" alt="{html.escape(self.alt)}">'
        )


@dataclass
class Section:
    """A heading, some prose, tables (lists of row dicts) and figures (PNG paths)."""

    title: str
    text: str = ""
    tables: list[tuple[str, list[dict[str, Any]]]] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)


def _table(caption: str, rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    columns = list(rows[0])
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
    body = "".join("<tr>" + "".join(_cell(r.get(c)) for c in columns) + "</tr>" for r in rows)
    return f"<table><caption>{html.escape(caption)}</caption><tr>{head}</tr>{body}</table>"


def _cell(value: Any) -> str:
    if isinstance(value, Thumbnail):
        return f"<td>{value.html()}</td>"
    return f"<td>{html.escape(_fmt(value))}</td>"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


def _figure(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(path.name)}">'
        f"<figcaption>{html.escape(path.name)}</figcaption></figure>"
    )


def write_report(
    directory: Path, title: str, sections: list[Section], data: dict[str, Any]
) -> Path:
    """Write ``report.html`` (self-contained) and ``metrics.json`` into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    parts = [
        f"<section><h2>{html.escape(s.title)}</h2><p>{html.escape(s.text)}</p>"
        + "".join(_table(caption, rows) for caption, rows in s.tables)
        + "".join(_figure(f) for f in s.figures)
        + "</section>"
        for s in sections
    ]
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:3px 8px;
text-align:right}}caption{{font-weight:bold;text-align:left}}figure{{display:inline-block;
margin:0.5em}}img{{max-width:520px}}img.thumb{{max-width:120px;display:block}}</style></head><body><h1>{html.escape(title)}</h1>
{"".join(parts)}</body></html>"""
    report = directory / "report.html"
    report.write_text(page, encoding="utf-8")
    (directory / "metrics.json").write_text(json.dumps(data, indent=2, default=str) + "\n")
    return report
