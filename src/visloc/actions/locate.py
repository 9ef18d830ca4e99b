"""Locate one image; list the methods and their options."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from visloc.io.images import check_focal, read_image_bytes
from visloc.methods import DEFAULT_METHOD, configure, methods
from visloc.results import Outcome, Table
from visloc.session import MapSession
from visloc.types import Localization

#: How each status reads in words.
STATUS_WORDS = {
    "localized": "localized",
    "ambiguous": "ambiguous between places",
    "uncertain": "uncertain",
    "not_found": "not found in this map",
    "insufficient_features": "too few features: turn and try again",
}


def locate(
    image: Path,
    db: str,
    map_name: str | None,
    method: str,
    *,
    overrides: list[str] | None = None,
    config: dict[str, Any] | None = None,
    focal: float | None = None,
) -> Localization:
    """Locate one image file in a stored map with a method (one map session)."""
    check_focal(focal, "--focal")
    configure(method, overrides, config)  # a bad option is refused before the map is read
    data = read_image_bytes(image)  # and a missing file
    with MapSession.open(db, map_name) as session:
        return session.locate(
            data, method=method, settings=overrides, config=config, focal=focal, name=str(image)
        )


def describe(result: Localization) -> Outcome:
    """An answer as lines and a candidate table (the JSON is the answer itself)."""
    lines = [
        f"{STATUS_WORDS.get(result.status, result.status)} "
        f"({result.method}, {result.n_features} features)"
    ]
    if result.place is not None:
        lines.append(f"  place {result.place}, score {result.score:g}")
    if result.places and result.status == "ambiguous":
        lines.append("  places: " + ", ".join(f"{p.place} ({p.score:g})" for p in result.places))
    if result.view is not None:
        line = f"  view {result.view.image} (place {result.view.place})"
        if result.view.position is not None:
            line += ", stored position " + ", ".join(f"{v:.3f}" for v in result.view.position)
            line += " m"
        lines.append(line)
    if result.camera_pose is not None:
        pose = result.camera_pose
        lines.append(
            "  camera_pose: position "
            + ", ".join(f"{v:.3f}" for v in pose.position)
            + f" m ({pose.estimator}, {pose.inliers} inliers, focal {pose.focal_px:.1f} px "
            f"from {pose.camera})"
        )
    for other in result.alternatives:
        lines.append(
            f"  alternative ({other.estimator}): position "
            + ", ".join(f"{v:.3f}" for v in other.position)
            + " m"
        )
    if result.reason:
        lines.append(f"  {result.reason}")
    tables = []
    if result.candidates:
        columns = ["rank", "score", "forward", "reverse", "mutual", "inliers", "image", "place"]
        rows = [
            [rank, c.score, c.forward, c.reverse, c.mutual, c.inliers, c.image, c.place]
            for rank, c in enumerate(result.candidates, start=1)
        ]
        # Columns no candidate fills are left out.
        used = [k for k in range(len(columns)) if any(row[k] is not None for row in rows)]
        tables.append(Table([columns[k] for k in used], [[r[k] for k in used] for r in rows]))
    notes = ["  " + ", ".join(f"{k} {v:.1f}" for k, v in result.timings.items())]
    return Outcome(result.to_dict(), lines=lines, tables=tables, notes=notes)


def list_methods() -> Outcome:
    """Every registered method with its options (the default first)."""
    specs = methods()
    lines = []
    for name, spec in specs.items():
        default = " (default)" if name == DEFAULT_METHOD else ""
        lines.append(f"{name}{default}: {spec.description}")
        lines.append("  options: " + json.dumps(dataclasses.asdict(spec.options)))
        if spec.indexer is not None:
            lines.append(
                f"  index ({spec.indexer.key}): "
                + json.dumps(dataclasses.asdict(spec.indexer.options))
            )
    return Outcome({name: spec.describe() for name, spec in specs.items()}, lines=lines)
