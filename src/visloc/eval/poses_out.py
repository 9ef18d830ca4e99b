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

from visloc.errors import DatasetError
from visloc.eval.queries import QueryOutcome
from visloc.io.colmap import colmap_pose
from visloc.mapping.overlap import recording_key
from visloc.store.records import StoredImage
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
    "right_at_1",
    "right_or_adjacent",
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
            # The truth's verdict where there is truth (None: no truth to score against).
            "right_at_1": o.right_at_1 if o.correct_at else None,
            "right_or_adjacent": o.right_or_adjacent,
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


#: Where a trajectory's timestamps come from, in the order they are tried.
TIME_SOURCES = ("recording", "file name", "frame number", "position")


def trajectory_time(name: str, index: int, recorded: float | None = None) -> tuple[float, str]:
    """A query's time in a trajectory file, and where it came from (:data:`TIME_SOURCES`):
    the recording's own (a video's or a bag's time, ``recorded``), else its file name when
    that is a number (TUM's ``1305031102.175304.png``), else the frame number in its name
    (7-Scenes ``frame-000123.color.jpg``: 123), else its position in the set — so that a
    tool that pairs by time (evo) compares the same frames whatever the stride."""
    if recorded is not None and math.isfinite(recorded):
        return float(recorded), "recording"
    stem = Path(name).name
    for suffix in Path(stem).suffixes[::-1]:
        stem = stem.removesuffix(suffix) if not suffix[1:].isdigit() else stem
    try:
        value = float(stem)
    except ValueError:
        value = math.nan
    if math.isfinite(value):
        return value, "file name"
    numbered = recording_key(name)
    if numbered is not None:
        return float(numbered[1]), "frame number"
    return float(index), "position"


def write_tum(outcomes: list[QueryOutcome], path: Path) -> tuple[int, str]:
    """The estimated poses as a TUM trajectory (``timestamp tx ty tz qx qy qz qw``, camera to
    world); queries without a pose are left out. Its header comment says where the
    timestamps came from (:func:`time_source`, what ``--json`` says). Returns the number
    written and that source."""
    poses = [
        (trajectory_time(o.query, index, o.timestamp)[0], [row[k] for k in TUM_VALUES])
        for index, (o, row) in enumerate(zip(outcomes, query_rows(outcomes), strict=True))
        if row["tx"] is not None
    ]
    return write_trajectory(poses, time_source(outcomes), path, "visloc estimated camera poses")


#: A TUM line's values after its timestamp.
TUM_VALUES = ("tx", "ty", "tz", "qx", "qy", "qz", "qw")


def write_trajectory(
    poses: list[tuple[float, list[float]]], source: str, path: Path, what: str
) -> tuple[int, str]:
    """TUM lines ``timestamp tx ty tz qx qy qz qw`` under a header naming ``what`` and where
    the timestamps came from (``source``); the number written and that source."""
    lines = [
        f"# {what}: timestamp tx ty tz qx qy qz qw",
        f"# timestamps: {source}"
        + (" (the query's position in its set)" if source == "position" else ""),
    ]
    lines += [f"{stamp:.6f} " + " ".join(f"{v:.9f}" for v in values) for stamp, values in poses]
    path.write_text("\n".join(lines) + "\n")
    return len(poses), source


def write_map_tum(images: list[StoredImage], path: Path) -> tuple[int, str]:
    """A map's camera poses as a TUM trajectory, in capture order (the images without a pose
    left out), timed as the queries' are (:func:`trajectory_time`); the number written and
    where the timestamps came from."""
    from scipy.spatial.transform import Rotation

    posed = sorted((i for i in images if i.pose is not None), key=lambda i: i.sequence_index)
    if not posed:
        raise DatasetError("the map has no camera poses to export")
    stamps = [trajectory_time(i.name, i.sequence_index) for i in posed]
    poses = np.stack([np.asarray(i.pose, np.float64) for i in posed])
    quaternions = Rotation.from_matrix(poses[:, :3, :3]).as_quat()
    values = np.concatenate([poses[:, :3, 3], quaternions], axis=1).tolist()
    return write_trajectory(
        [(stamp, row) for (stamp, _), row in zip(stamps, values, strict=True)],
        least_exact([source for _, source in stamps]),
        path,
        "visloc map camera poses",
    )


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
    # The JSON lines also carry each query's stage timings (milliseconds per stage).
    lines = [row | {"timings": o.timings} for row, o in zip(rows, outcomes, strict=True)]
    paths["jsonl"].write_text("".join(json.dumps(line) + "\n" for line in lines))
    write_tum(outcomes, paths["tum"])
    write_colmap_images(outcomes, paths["colmap"])
    return paths


def time_source(outcomes: list[QueryOutcome]) -> str:
    """Where the trajectory files' timestamps of these outcomes come from: the least exact
    source any of them needs (what the header comment and ``--json`` say)."""
    return least_exact(
        [trajectory_time(o.query, k, o.timestamp)[1] for k, o in enumerate(outcomes)]
    )


def least_exact(sources: list[str]) -> str:
    """Of several timestamps' sources, the last in :data:`TIME_SOURCES` ("position": none)."""
    return max(sources, key=TIME_SOURCES.index) if sources else "position"
