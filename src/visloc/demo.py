"""`visloc demo`: the main job on the embedded default (SQLite file, local executor).

Estimates the colour camera's focal length from posed frames, builds a 3D feature map from
every 4th 7-Scenes frame, locates held-out frames with the default method and the thesis
method, then a few of them metrically with asift-3d, prints them against the truth and writes
the HTML report.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path

from rich.console import Console
from rich.table import Table

from visloc.engine import LocalExecutor
from visloc.errors import NotFoundError
from visloc.eval.calibration import focal_study
from visloc.eval.queries import load_queries
from visloc.eval.report import Section, write_report
from visloc.eval.studies import queries_section, run_methods
from visloc.io.layouts import get_reader
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.build import build_map
from visloc.methods import DEFAULT_METHOD, configure
from visloc.store import MapStore

SCENE = "7scenes-redkitchen"
MAP_STRIDE = 4
QUERY_STRIDE, QUERY_OFFSET = 20, 2
SHOWN = 8
#: Held-out frames located metrically (asift-3d takes seconds each against 200 scans).
METRIC_QUERIES = 6

ProgressFactory = Callable[[str, bool], AbstractContextManager[Callable[[int, int], None]]]


def run_demo(
    data: Path, db: str, report_dir: Path, console: Console, progress_bar: ProgressFactory
) -> Path:
    """Run the demo; returns the report path."""
    scene = data / SCENE
    if not (scene / "camera-intrinsics.txt").is_file():
        raise NotFoundError(
            f"no 7-Scenes data at {scene}: point VISLOC_DATA (or --data) at the folder that "
            f"holds {SCENE}/ (the project's shared data, ../shared/data from the repo root)"
        )
    calibration = focal_study(scene)
    focal = round(calibration["estimated_focal"], 1)
    console.print(
        f"colour focal length from {calibration['pairs']} posed frame pairs: {focal} px "
        f"(median reprojection {calibration['estimated_median_px']:.2f} px; the shipped K says "
        f"{calibration['shipped_focal']:g})"
    )
    dataset = get_reader("7scenes").read(scene, SevenScenesOptions(stride=MAP_STRIDE, focal=focal))
    console.print(
        f"building map '{SCENE}' from {len(dataset.images)} frames (every {MAP_STRIDE}th) into {db}"
    )
    with MapStore.open(db, create=True) as store:
        with LocalExecutor() as executor, progress_bar("features", True) as bar:
            summary = build_map(dataset, store, executor, name=SCENE, replace=True, progress=bar)
        console.print(
            f"  {summary.places} places, {summary.edges} edges, {summary.images} images,"
            f" {summary.features} features, {summary.seconds:.1f} s"
        )
        map_data = store.load_map(SCENE)
    queries = load_queries(
        "7scenes",
        scene,
        SevenScenesOptions(stride=QUERY_STRIDE, offset=QUERY_OFFSET),
        None,
        map_data,
    )
    reports = run_methods(
        map_data,
        queries,
        [configure(DEFAULT_METHOD), configure("thesis-sift")],
        lambda label: progress_bar(label, True),
    )
    default = reports[0]
    truth = {q.name: q.truth_place for q in queries}
    table = Table(
        "query",
        "true place",
        "found",
        "matched view",
        "score",
        "status",
        "error m",
        title=f"{SHOWN} held-out frames, method {default.method}",
    )
    for outcome in _spread(default.outcomes, SHOWN):
        mark = "[green]✓[/]" if outcome.place_correct else "[red]✗[/]"
        table.add_row(
            Path(outcome.query).name,
            truth[outcome.query],
            f"{mark} {outcome.place}",
            Path(outcome.image or "").name,
            f"{outcome.score:g}",
            outcome.status,
            f"{outcome.position_error_m:.2f}" if outcome.position_error_m is not None else "",
        )
    console.print(table)
    summary_rows = Table(
        "method",
        "view recall@1",
        "place recall@1",
        "recall@5",
        "uncertain",
        "median ms",
        caption="view: the matched view within 0.5 m and 30° of the query's true pose",
    )
    for r in reports:
        m = r.metrics
        summary_rows.add_row(
            r.method,
            f"{m['recall_at_1']:.3f}",
            f"{m['place_recall_at_1']:.3f}",
            f"{m['recall_at_5']:.3f}",
            f"{m['uncertain_share']:.3f}",
            f"{m['median_latency_ms']:.0f}",
        )
    console.print(summary_rows)
    metric = run_methods(
        map_data,
        _spread(queries, METRIC_QUERIES),
        [configure("asift-3d")],
        lambda label: progress_bar(label, True),
    )[0]
    poses = Table(
        "query",
        "status",
        "PnP inliers",
        "position error m",
        "rotation error °",
        "ms",
        title=f"metric pose, method {metric.method} (camera position and heading)",
    )
    for outcome in metric.outcomes:
        poses.add_row(
            Path(outcome.query).name,
            outcome.status,
            f"{outcome.score:g}",
            _number(outcome.pose_position_error_m, "{:.3f}"),
            _number(outcome.pose_rotation_error_deg, "{:.2f}"),
            f"{outcome.latency_ms:.0f}",
        )
    console.print(poses)
    reports.append(metric)
    sections = [
        Section(
            "Map",
            f"{summary.images} frames of {SCENE} in {summary.places} places "
            f"derived from camera poses; {summary.features} SIFT features.",
            tables=[("build", [summary.to_dict() | {"skipped": len(summary.skipped)}])],
        ),
        queries_section(reports, report_dir, "7scenes held-out frames", map_data),
        Section(
            "Answers",
            tables=[
                (
                    f"{r.method}: per query",
                    [
                        {
                            "query": o.query,
                            "true place": truth[o.query],
                            "place": o.place,
                            "image": o.image,
                            "score": o.score,
                            "status": o.status,
                            "correct": o.correct_at[:1] == [True],
                            "position error m": o.position_error_m,
                        }
                        for o in r.outcomes
                    ],
                )
                for r in reports
            ],
        ),
    ]
    page = write_report(
        report_dir,
        "visloc demo",
        sections,
        {"build": summary.to_dict(), "methods": {r.method: r.metrics for r in reports}},
    )
    console.print(f"report: {page}")
    return page


def _spread(items: list, count: int) -> list:
    """Up to ``count`` items spread evenly over the list."""
    return items[:: max(1, len(items) // count)][:count]


def _number(value: float | None, form: str) -> str:
    return "" if value is None else form.format(value)
