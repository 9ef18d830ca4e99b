"""`visloc demo`: the main job on the embedded default (SQLite file, local executor).

Two maps a newcomer can judge the default method by, neither of them easy:
1. **A building** — ie-tower, 25 levels walked with a phone (every 2nd image of the published
   gallery): the published queries (every 10th) answer a level, or say they cannot.
2. **A room in 3-D** — 7-Scenes red kitchen, the first pass (every 10th of frames 0-399, the
   colour focal length estimated from the frames first) as a 3-D feature map; frames of the
   second pass (400-799) get a metric camera pose, against the thesis' node matching.
The report shows every query with its thumbnail and its matched view's, the status in words,
failures first; precision/recall plots and pose errors beside them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path

from rich.console import Console
from rich.table import Table

from visloc.engine import LocalExecutor
from visloc.errors import NotFoundError
from visloc.eval.calibration import focal_study
from visloc.eval.queries import QueryOutcome, QueryReport, load_queries
from visloc.eval.report import Section, Thumbnail, write_report
from visloc.eval.studies import queries_section, run_methods
from visloc.io.layouts import Dataset, Query, get_reader, read_dataset
from visloc.io.layouts.csv_index import CsvOptions
from visloc.io.layouts.sevenscenes import SevenScenesOptions
from visloc.mapping.build import BuildSummary, build_map
from visloc.methods import DEFAULT_METHOD, configure
from visloc.session import MapSession
from visloc.store import MapData, MapStore
from visloc.tracking import open_tracker

SCENE = "7scenes-redkitchen"
TOWER = "ie-tower"
#: The 3-D map: the half map of docs/results.md; queries from the second pass.
HALF_STRIDE, HALF_UNTIL = 10, 400
#: Every 20th frame of the map's 400 starts a focal-length pair: 20 pairs.
CALIBRATION_STRIDE = 20
CROSS_STRIDE, CROSS_FROM, CROSS_UNTIL = 20, 400, 800
#: ie-tower: every 2nd gallery image in the map, every 10th published query.
TOWER_MAP_EVERY, TOWER_QUERY_EVERY = 2, 10
#: Streams: the corridor's second pass on its first, and every 4th frame of the kitchen's
#: second pass on the 3-D map.
CORRIDOR = "corridor"
STREAM_STRIDE = 4

ProgressFactory = Callable[[str, bool], AbstractContextManager[Callable[[int, int], None]]]


def run_demo(
    data: Path, db: str, report_dir: Path, console: Console, progress_bar: ProgressFactory
) -> Path:
    """Run the demo; returns the report path."""
    scene, tower = data / SCENE, data / TOWER
    markers = (
        (scene, "camera-intrinsics.txt"),
        (tower, "metadata.csv"),
        (data / CORRIDOR, "ground_truth.csv"),
    )
    for folder, marker in markers:
        if not (folder / marker).is_file():
            raise NotFoundError(
                f"no {folder.name} data at {folder}: point VISLOC_DATA (or --data) at the "
                "folder that holds it (the project's shared data, ../shared/data from the repo)"
            )
    report_dir.mkdir(parents=True, exist_ok=True)
    bars = lambda label: progress_bar(label, True)  # noqa: E731
    with MapStore.open(db, create=True) as store:
        tower_map, tower_build, tower_queries = _tower(tower, store, console, progress_bar)
        with MapSession.over(tower_map) as session:
            tower_report = run_methods(session, tower_queries, [configure(DEFAULT_METHOD)], bars)
        _summary(console, f"{TOWER}: {len(tower_queries)} published queries", tower_report)
        # The map's own frames only: no query frame calibrates the camera it is scored with.
        calibration = focal_study(scene, stride=CALIBRATION_STRIDE, until=HALF_UNTIL)
        focal = round(calibration["estimated_focal"], 1)
        console.print(
            f"colour focal length from {calibration['pairs']} posed pairs of the map's frames: "
            f"{focal} px (the shipped K says {calibration['shipped_focal']:g})"
        )
        room_map, room_build, room_queries = _room(scene, focal, store, console, progress_bar)
        with MapSession.over(room_map) as session:
            methods = [configure(DEFAULT_METHOD), configure("thesis-sift")]
            room_reports = run_methods(session, room_queries, methods, bars)
        _summary(console, f"{SCENE}: second-pass frames", room_reports)
        _poses(console, room_reports[0])
        corridor_map, _ = _build(
            read_dataset("sequence", data / CORRIDOR / "ref"),
            CORRIDOR,
            store,
            progress_bar,
        )
    streams = [
        _stream(db, CORRIDOR, _corridor_stream(data, corridor_map), report_dir, bars),
        _stream(db, SCENE, _room_stream(scene, room_map), report_dir, bars),
    ]
    _stream_summary(console, streams)
    sections = [
        Section(
            "Maps",
            f"{TOWER}: every {TOWER_MAP_EVERY}nd gallery image, a place per level. {SCENE}: every "
            f"{HALF_STRIDE}th of frames 0-{HALF_UNTIL - 1} with depth (a 3-D feature map), places "
            f"from the camera poses; colour focal length {focal} px estimated from the frames.",
            tables=[("builds", [tower_build.to_dict(), room_build.to_dict()])],
        ),
        queries_section(tower_report, report_dir, f"{TOWER} published queries"),
        _answers_section(
            f"{TOWER}: every query, failures first", tower_report[0], tower_queries, tower_map
        ),
        queries_section(room_reports, report_dir, f"{SCENE} second pass", room_map),
        _answers_section(
            f"{SCENE}: every query, failures first", room_reports[0], room_queries, room_map
        ),
        _streams_section(streams),
    ]
    page = write_report(
        report_dir,
        "visloc demo",
        sections,
        {
            "builds": {TOWER: tower_build.to_dict(), SCENE: room_build.to_dict()},
            TOWER: {r.method: r.metrics for r in tower_report},
            SCENE: {r.method: r.metrics for r in room_reports},
            "streams": {label: {r.method: r.metrics for r in runs} for label, runs, _ in streams},
            "focal_px": focal,
        },
    )
    console.print(f"report: {page}")
    return page


def _build(
    dataset: Dataset, name: str, store: MapStore, progress_bar: ProgressFactory
) -> tuple[MapData, BuildSummary]:
    """The map built (replacing one of that name) and read back, features on demand."""
    with LocalExecutor() as executor, progress_bar("features", True) as bar:
        summary = build_map(dataset, store, executor, name=name, replace=True, progress=bar)
    return store.load_map(name, features="lazy"), summary


def _tower(
    root: Path, store: MapStore, console: Console, progress_bar: ProgressFactory
) -> tuple[MapData, BuildSummary, list[Query]]:
    reader = get_reader("csv")
    options = CsvOptions(index="metadata.csv", place_column="floor")
    dataset = reader.read(root, options)
    dataset = dataclasses.replace(dataset, images=dataset.images[::TOWER_MAP_EVERY])
    console.print(f"building map '{TOWER}' from {len(dataset.images)} gallery images")
    map_data, summary = _build(dataset, TOWER, store, progress_bar)
    queries = load_queries("csv", root, options, None, map_data)[::TOWER_QUERY_EVERY]
    return map_data, summary, queries


def _room(
    scene: Path, focal: float, store: MapStore, console: Console, progress_bar: ProgressFactory
) -> tuple[MapData, BuildSummary, list[Query]]:
    options = SevenScenesOptions(stride=HALF_STRIDE, until=HALF_UNTIL, focal=focal)
    dataset = get_reader("7scenes").read(scene, options)
    console.print(f"building map '{SCENE}' from {len(dataset.images)} frames with depth")
    map_data, summary = _build(dataset, SCENE, store, progress_bar)
    query_options = SevenScenesOptions(stride=CROSS_STRIDE, offset=CROSS_FROM, until=CROSS_UNTIL)
    return map_data, summary, load_queries("7scenes", scene, query_options, None, map_data)


def _summary(console: Console, title: str, reports: list[QueryReport]) -> None:
    table = Table(
        "method",
        "place right",
        "localized",
        "confident, wrong place",
        "metric pose",
        "median ms",
        title=title,
    )
    for r in reports:
        m = r.metrics
        # Confident and in the wrong place (the metrics' false_positive_rate judges the view).
        wrong = sum(o.status == "localized" and o.place_correct is False for o in r.outcomes)
        table.add_row(
            r.method,
            f"{m['place_recall_at_1']:.3f}",
            f"{1 - m['uncertain_share']:.3f}",
            f"{wrong / max(len(r.outcomes), 1):.3f}",
            f"{m.get('pose_share', 0.0):.3f}",
            f"{m['median_latency_ms']:.0f}",
        )
    console.print(table)


#: The streams' columns: (heading, metric).
STREAM_COLUMNS = (
    ("right", "recall_at_1"),
    ("localized", "localized_share"),
    ("precision when localized", "precision_when_localized"),
    ("metric pose", "pose_share"),
    ("median ms", "median_latency_ms"),
)


def _stream_summary(console: Console, streams: list[tuple[str, list[QueryReport], Path]]) -> None:
    table = Table("stream", "run", *(h for h, _ in STREAM_COLUMNS), title="streams, tracked")
    for label, reports, _ in streams:
        for r in reports:
            values = [r.metrics.get(key) for _, key in STREAM_COLUMNS]
            cells = [
                "" if v is None else f"{v:.0f}" if k == "median_latency_ms" else f"{v:.3f}"
                for v, (_, k) in zip(values, STREAM_COLUMNS, strict=True)
            ]
            table.add_row(label, r.method, *cells)
    console.print(table)


def _poses(console: Console, report: QueryReport) -> None:
    m = report.metrics
    console.print(
        f"{report.method} metric poses: {m.get('pose_share', 0):.0%} of queries; median error "
        f"{m.get('pose_position_error_median_m', float('nan')):.3f} m, "
        f"{m.get('pose_rotation_error_median_deg', float('nan')):.2f}°; within (5 cm, 5°) "
        f"{m.get('pose_within_0.05m_5deg', 0):.0%}, within (25 cm, 2°) "
        f"{m.get('pose_within_0.25m_2deg', 0):.0%}",
        markup=False,
    )


def in_words(outcome: QueryOutcome, truth: str | None) -> str:
    """A query's answer as a sentence a newcomer reads."""
    if outcome.status == "localized":
        verdict = "right" if outcome.place == truth else f"WRONG (truth: {truth})"
        return f"localized in {outcome.place}: {verdict}"
    said = {
        "ambiguous": outcome.reason or "ambiguous: two or more places look alike",
        "not_found": "not found: nothing in this map agrees with the image",
        "insufficient_features": "too few features: turn and try again",
        "uncertain": "uncertain: the score is below the method's threshold",
        "error": f"error: {outcome.error}",
    }
    return said.get(outcome.status, outcome.status) + (f" (truth: {truth})" if truth else "")


def _answers_section(
    title: str, report: QueryReport, queries: list[Query], map_data: MapData
) -> Section:
    """One row per query, failures first: thumbnails, the status in words, pose errors."""
    query_of = {q.name: q for q in queries}
    path_of = {i.name: i.path for i in map_data.images}

    def failed(o: QueryOutcome) -> bool:
        return o.status != "localized" or o.place != query_of[o.query].truth_place

    rows = []
    for o in sorted(report.outcomes, key=lambda o: (not failed(o), o.query)):
        query = query_of[o.query]
        rows.append(
            {
                "query": Thumbnail.of(query.path),
                "matched view": Thumbnail.of(path_of[o.image]) if o.image in path_of else None,
                "answer": in_words(o, query.truth_place),
                "position error m": o.pose_position_error_m,
                "rotation error °": o.pose_rotation_error_deg,
                "ms": o.latency_ms,
                "image": Path(o.query).name,
            }
        )
    wrong = sum(failed(o) for o in report.outcomes)
    return Section(
        title,
        f"{report.method}: {wrong} of {len(report.outcomes)} queries not localized in their true "
        "place (first), then the rest.",
        tables=[("answers", rows)],
    )


def _corridor_stream(data: Path, corridor_map: MapData) -> list[Query]:
    root = data / CORRIDOR
    options = get_reader("sequence").options
    truth = root / "ground_truth.csv"
    return load_queries("sequence", root / "query", options, truth, corridor_map)


def _room_stream(scene: Path, room_map: MapData) -> list[Query]:
    options = SevenScenesOptions(stride=STREAM_STRIDE, offset=CROSS_FROM, until=CROSS_UNTIL)
    return load_queries("7scenes", scene, options, None, room_map)


def _stream(
    db: str,
    name: str,
    queries: list[Query],
    report_dir: Path,
    bars: Callable[[str], AbstractContextManager[Callable[[int, int], None]]],
) -> tuple[str, list[QueryReport], Path]:
    """A map's query sequence tracked as one stream beside the same frames judged alone: the
    two runs, and the trail figure."""
    from visloc.eval.track import (
        fold_stream,
        observe_stream,
        stream_metrics,
        stream_reports,
        trail_figure,
    )

    with MapSession(db, name) as session:
        tracker = open_tracker(session)
        poses = {i.name: i.pose for i in session.data.images}
        with bars(f"{name}: {len(queries)} frames as a stream") as bar:
            stream, single = observe_stream(tracker, queries, poses, bar)
        run = fold_stream(tracker, stream, poses)
        figure = trail_figure(
            {"tracked": run.outcomes, "single frames": single},
            queries,
            session.data,
            report_dir / f"trail_{name}.png",
            f"{name}: the stream, tracked and frame by frame",
        )
    return name, stream_reports(DEFAULT_METHOD, single, run, stream_metrics(run)), figure


def _streams_section(streams: list[tuple[str, list[QueryReport], Path]]) -> Section:
    """The tracked streams: their metrics beside single frames, and their trails."""
    rows = [
        {"stream": label, "run": r.method, **{c: r.metrics.get(c) for _, c in STREAM_COLUMNS}}
        for label, reports, _ in streams
        for r in reports
    ]
    return Section(
        "Streams: tracked frame by frame",
        "Each sequence as a camera stream: a belief over the map's images carried from frame to "
        "frame (visloc.tracking), beside the same frames judged one by one.",
        tables=[("streams", rows)],
        figures=[figure for _, _, figure in streams],
    )
