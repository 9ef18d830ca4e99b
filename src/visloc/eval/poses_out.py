"""Estimated poses out of visloc, in the formats other tools read: a TUM trajectory, a COLMAP
``images.txt``, and one row per query as CSV and as JSON lines (what evo, spreadsheets and
users' own plots load)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from visloc.eval.queries import QueryOutcome
from visloc.io.colmap import colmap_pose
from visloc.types import Localization

#: The per-query table's columns, in order.
COLUMNS = (
    "query",
    "status",
    "place",
    "view",
    "tx",
    "ty",
    "tz",
    "qx",
    "qy",
    "qz",
    "qw",
    "inliers",
    "focal_px",
    "pose_position_error_m",
    "pose_rotation_error_deg",
    "view_position_error_m",
    "view_rotation_error_deg",
    "place_correct",
    "latency_ms",
    "error",
)


def query_rows(outcomes: list[QueryOutcome]) -> list[dict[str, Any]]:
    """One dict per query: the answer, the camera-to-world pose (translation and unit
    quaternion, scalar last) where one was estimated, and the errors where truth exists."""
    from scipy.spatial.transform import Rotation  # half a second to import: only here

    rows = []
    for o in outcomes:
        row: dict[str, Any] = dict.fromkeys(COLUMNS)
        row |= {
            "query": o.query,
            "status": o.status,
            "place": o.place,
            "view": o.image,
            "inliers": o.inliers,
            "focal_px": o.focal_px,
            "pose_position_error_m": o.pose_position_error_m,
            "pose_rotation_error_deg": o.pose_rotation_error_deg,
            "view_position_error_m": o.position_error_m,
            "view_rotation_error_deg": o.rotation_error_deg,
            "place_correct": o.place_correct,
            "latency_ms": round(o.latency_ms, 3),
            "error": o.error,
        }
        if o.pose is not None:
            pose = np.asarray(o.pose, np.float64)
            quaternion = Rotation.from_matrix(pose[:3, :3]).as_quat()
            row |= dict(zip(("tx", "ty", "tz"), pose[:3, 3].tolist(), strict=True))
            row |= dict(zip(("qx", "qy", "qz", "qw"), quaternion.tolist(), strict=True))
        rows.append(row)
    return rows


def outcome_of(query: str, answer: Localization) -> QueryOutcome:
    """One answer without ground truth, as a row of the per-query files (``visloc locate``)."""
    pose = answer.camera_pose
    return QueryOutcome(
        query=query,
        status=answer.status,
        score=float(answer.score or 0.0),
        correct_at=[],
        place=answer.place,
        image=None if answer.view is None else answer.view.image,
        latency_ms=float(sum(answer.timings.values())),
        pose=None if pose is None else np.array(pose.camera_to_world),
        focal_px=None if pose is None else pose.focal_px,
        inliers=None if pose is None else pose.inliers,
    )


def timestamp(name: str, index: int) -> float:
    """A query's time for a trajectory: its file name when that is a number (TUM's
    ``1305031102.175304.png``), else its position in the query set."""
    stem = Path(name).name
    for suffix in Path(stem).suffixes[::-1]:
        stem = stem.removesuffix(suffix) if not suffix[1:].isdigit() else stem
    try:
        value = float(stem)
    except ValueError:
        return float(index)
    return value if math.isfinite(value) else float(index)


def write_tum(outcomes: list[QueryOutcome], path: Path) -> int:
    """The estimated poses as a TUM trajectory (``timestamp tx ty tz qx qy qz qw``, camera to
    world); queries without a pose are left out. Returns the number written."""
    lines = ["# visloc estimated camera poses: timestamp tx ty tz qx qy qz qw"]
    for index, row in enumerate(query_rows(outcomes)):
        if row["tx"] is None:
            continue
        values = [row[k] for k in ("tx", "ty", "tz", "qx", "qy", "qz", "qw")]
        stamp = timestamp(row["query"], index)
        lines.append(f"{stamp:.6f} " + " ".join(f"{v:.9f}" for v in values))
    path.write_text("\n".join(lines) + "\n")
    return len(lines) - 1


def write_colmap_images(outcomes: list[QueryOutcome], path: Path) -> int:
    """The estimated poses as COLMAP's ``images.txt``: world-to-camera rotation (QW QX QY QZ)
    and translation, camera 1, an empty 2-D point line per image."""
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    written = 0
    for o in outcomes:
        if o.pose is None:
            continue
        written += 1
        lines += [f"{written} {colmap_pose(o.pose)} 1 {o.query}", ""]
    path.write_text("\n".join(lines) + "\n")
    return written


def write_poses(outcomes: list[QueryOutcome], folder: Path) -> dict[str, Path]:
    """Every format into ``folder``: queries.csv, queries.jsonl, poses.tum, images.txt."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = query_rows(outcomes)
    paths = {
        "csv": folder / "queries.csv",
        "jsonl": folder / "queries.jsonl",
        "tum": folder / "poses.tum",
        "colmap": folder / "images.txt",
    }
    with paths["csv"].open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in rows)
    paths["jsonl"].write_text("".join(json.dumps(row) + "\n" for row in rows))
    write_tum(outcomes, paths["tum"])
    write_colmap_images(outcomes, paths["colmap"])
    return paths
