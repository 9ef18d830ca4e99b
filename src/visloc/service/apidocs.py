"""The API as one self-contained HTML page, made from the OpenAPI schema."""

from __future__ import annotations

import html
from typing import Any


def api_docs(schema: dict[str, Any], nonce: str) -> str:
    """The API as one self-contained HTML page (no scripts, no external assets; its style
    sheet carries ``nonce``)."""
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
        f"<style nonce='{nonce}'>"
        "body{font-family:system-ui,sans-serif;margin:2rem}td{padding:.3rem .8rem;"
        "border-bottom:1px solid #ddd;vertical-align:top}</style></head><body>"
        '<h1>visloc API</h1><p>Errors are JSON <code>{"error", "detail"}</code> with a 4xx '
        "status, or 503/504 with <code>Retry-After</code>. The OpenAPI schema is at "
        "<a href='/openapi.json'>/openapi.json</a>.</p><table><tr><th>verb</th><th>path</th>"
        "<th>what</th><th>body</th></tr>" + "".join(rows) + "</table></body></html>"
    )
