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


#: A table with more columns than this and few rows is shown turned (a row per column).
WIDE_COLUMNS = 8


def _table(caption: str, rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    columns = list(rows[0])
    if len(columns) > WIDE_COLUMNS and len(rows) <= WIDE_COLUMNS:
        # A wide table of a few runs (a metrics table): a row per metric, a column per run.
        first = columns[0]
        keys = list(dict.fromkeys(k for r in rows for k in r if k != first))
        rows = [{first: k, **{_fmt(r.get(first)): r.get(k) for r in rows}} for k in keys]
        columns = list(rows[0])
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
    body = "".join("<tr>" + "".join(_cell(r.get(c)) for c in columns) + "</tr>" for r in rows)
    table = f"<table><caption>{html.escape(caption)}</caption><tr>{head}</tr>{body}</table>"
    return f'<div class="wide">{table}</div>'


def _cell(value: Any) -> str:
    if isinstance(value, Thumbnail):
        return f"<td>{value.html()}</td>"
    return f"<td>{html.escape(_fmt(value))}</td>"


#: Items of a list shown in one cell; the rest are counted.
LIST_ITEMS = 5


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_fmt(v)}" for k, v in value.items())
    if isinstance(value, list | tuple):
        if not value:
            return "none"
        if len(value) <= LIST_ITEMS and all(isinstance(v, int | float) for v in value):
            return ", ".join(_fmt(v) for v in value)  # numbers (a range, a pair): as they are
        shown = [
            " ".join(_fmt(v) for v in item.values()) if isinstance(item, dict) else _fmt(item)
            for item in value[:LIST_ITEMS]
        ]
        more = len(value) - LIST_ITEMS
        return f"{len(value)}: " + "; ".join(shown) + (f"; and {more} more" if more > 0 else "")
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
    """Write ``report.html`` (self-contained) and ``metrics.json`` into ``directory``; the
    page ends with a glossary of the metrics its tables show."""
    from visloc.eval.glossary import glossary_rows

    directory.mkdir(parents=True, exist_ok=True)
    shown = [
        str(v) for s in sections for _, rows in s.tables for r in rows for v in (*r, *r.values())
    ]
    glossary = glossary_rows(shown)
    if glossary:
        sections = [
            *sections,
            Section("Glossary", "What each metric above means.", [("metrics", glossary)]),
        ]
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
margin:0.5em}}.wide{{overflow-x:auto;max-width:100%}}img{{max-width:520px}}img.thumb{{max-width:120px;display:block}}</style></head><body><h1>{html.escape(title)}</h1>
{"".join(parts)}</body></html>"""
    report = directory / "report.html"
    report.write_text(page, encoding="utf-8")
    (directory / "metrics.json").write_text(json.dumps(data, indent=2, default=str) + "\n")
    return report
