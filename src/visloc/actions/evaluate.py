"""Evaluation actions: each runs a study, writes its report and returns the tables to show."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any, TypeVar

from visloc.config import apply_overrides, config_assignments
from visloc.engine import LocalExecutor
from visloc.errors import DatasetError, Interrupted, OptionError
from visloc.eval.report import Section, write_report
from visloc.io.images import check_focal
from visloc.io.layouts import get_reader
from visloc.methods import ConfiguredMethod, configure
from visloc.results import Outcome, Table
from visloc.store import MapData, MapStore
from visloc.tracking import open_tracker

Progress = Callable[[int, int], None]
ProgressFactory = Callable[[str], AbstractContextManager[Progress]]


def _finish(
    metrics: dict[str, Any], sections: list[Section], report: Path, title: str, tables: list[Table]
) -> Outcome:
    page = write_report(report, title, sections, metrics)
    return Outcome(metrics, tables=tables, report=str(page))


def _load(db: str, map_name: str | None) -> MapData:
    with MapStore.open(db) as store:
        return store.load_map(map_name)


Number = TypeVar("Number", int, float)


def parse_numbers(text: str, kind: type[Number], option: str) -> list[Number]:
    """A comma-separated list of numbers (ints or floats), or an OptionError naming it."""
    try:
        return [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise OptionError(f"{option} takes comma-separated numbers, got {text[:80]!r}") from None


def query_options(layout: str, flags: dict[str, Any]) -> Any:
    """A query layout's options from the flags it has (others must be left unset)."""
    reader = get_reader(layout)
    known = {f.name for f in dataclasses.fields(reader.options)}
    assignments = []
    for key, value in flags.items():
        if value is None:
            continue
        if key not in known:
            raise OptionError(f"--{key.replace('_', '-')} is not an option of --layout {layout}")
        assignments.append(f"{key}={json.dumps(value)}")
    return apply_overrides(reader.options, assignments)


def loo(
    db: str,
    map_name: str | None,
    method: ConfiguredMethod[Any],
    report: Path,
    *,
    max_images: int | None,
    workers: int,
    progress: ProgressFactory,
) -> Outcome:
    """Leave-one-out: every image held out in turn; sum, max and 2·min scores compared."""
    from visloc.eval.studies import loo_study, node_matching_method

    node_matching_method(method, "eval loo")
    map_data = _load(db, map_name)
    with LocalExecutor(workers) as executor, progress("leave-one-out") as bar:
        metrics, section = loo_study(
            map_data, method, executor, report, max_images=max_images, progress=bar
        )
    tables = [
        Table(
            ["score", "accuracy", "error %", "AUC"],
            [[s, m["accuracy"], m["error_pct"], m["auc"]] for s, m in metrics["scores"].items()],
        )
    ]
    tables += [
        Table.of(m["per_place"], ["place", "images", "misclassified", "error_pct"], f"score {s}")
        for s, m in metrics["scores"].items()
    ]
    return _finish(metrics, [section], report, "visloc leave-one-out", tables)


def mapsize(
    db: str,
    map_name: str | None,
    method: ConfiguredMethod[Any],
    report: Path,
    *,
    budgets: list[int],
    max_images: int | None,
    workers: int,
    progress: ProgressFactory,
) -> Outcome:
    """Error rate and localization time against the number of features per place."""
    from visloc.eval.studies import mapsize_study, node_matching_method

    node_matching_method(method, "eval mapsize")
    map_data = _load(db, map_name)
    with LocalExecutor(workers) as executor, progress("feature budgets") as bar:
        metrics, section = mapsize_study(
            map_data, method, executor, report, budgets=budgets, max_images=max_images, progress=bar
        )
    columns = ["features_per_image", "mean_features_per_place", "error_pct", "ms_per_query"]
    return _finish(
        metrics, [section], report, "visloc map size", [Table.of(metrics["rows"], columns)]
    )


def queries(
    db: str,
    map_name: str | None,
    methods: list[str],
    layout: str,
    root: Path,
    layout_options: Any,
    truth: Path | None,
    report: Path,
    *,
    overrides: list[str] | None,
    config: dict[str, Any] | None,
    progress: ProgressFactory,
    focal: float | None = None,
) -> Outcome:
    """Locate a query set with ground truth: recall@k, precision/recall, latency, map bytes;
    ``focal``: the queries' camera (pixels; default: each method's, the map's scaled)."""
    from visloc.eval.queries import QUERY_COLUMNS, load_queries
    from visloc.eval.studies import run_methods
    from visloc.session import MapSession

    check_focal(focal, "--focal")
    configured = [configure(name, overrides, config) for name in methods]
    stopped: Interrupted | None = None
    with MapSession(db, map_name) as session:
        map_data = session.data
        stored = session.store.stored_bytes(map_data.info.name)
        query_list = load_queries(layout, root, layout_options, truth, map_data)
        try:
            reports = run_methods(session, query_list, configured, progress, focal)
        except Interrupted as stop:
            stopped, reports = stop, stop.partial
            if not reports:
                raise Interrupted.of(
                    stop, kept="stopped before the first answer: nothing written"
                ) from None
    for run, method in zip(reports, configured, strict=False):
        run.metrics["map_bytes"] = method.spec.map_bytes(stored)
    columns = ("method", QUERY_COLUMNS)
    done = _query_reports(reports, map_data, root, report, columns, "visloc query evaluation")
    if stopped is not None:
        answered = ", ".join(f"{r.method} {len(r.outcomes)}" for r in reports) or "none"
        raise Interrupted.of(
            stopped, kept=f"queries answered before the stop ({answered} of {len(query_list)}), "
            f"with their metrics, in {report}",
        )  # fmt: skip
    return done


def _query_reports(
    reports: list[Any],
    map_data: MapData,
    root: Path,
    report: Path,
    columns: tuple[str, list[str]],
    title: str,
    extra: dict[str, Any] | None = None,
    figures: list[Path] | None = None,
) -> Outcome:
    """The outcome of query-set runs (one per method or run): metrics by run, a table of
    ``columns`` (the first column's name, then the metrics), the report section, and per
    query, with the estimated poses as TUM and COLMAP files, in <report>/<run>/."""
    from visloc.eval.poses_out import time_source, write_poses
    from visloc.eval.studies import queries_section

    metrics = {
        "map": map_data.info.name,
        "queries": str(root),
        **(extra or {}),
        "methods": {r.method: r.metrics for r in reports},
        # Where each run's poses.tum takes its timestamps (the header comment says it too).
        "timestamps": {r.method: time_source(r.outcomes) for r in reports},
    }
    first, names = columns
    table = Table(
        [first, *names], [[r.method, *(r.metrics.get(k) for k in names)] for r in reports]
    )
    section = queries_section(reports, report, root.name or "queries", map_data)
    section.figures += figures or []
    for run in reports:
        write_poses(run.outcomes, report / run.method)
    return _finish(metrics, [section], report, title, [table])


def compact(
    db: str,
    map_name: str | None,
    layout: str,
    root: Path,
    layout_options: Any,
    truth: Path | None,
    report: Path,
    *,
    psis: list[int],
    eliminated: list[float],
    overrides: list[str] | None,
    config: dict[str, Any] | None,
    progress: ProgressFactory,
) -> Outcome:
    """Compact map variants: precision at 60 % recall, accuracy, map size, time (Table 1)."""
    from visloc.eval.compact import compact_study
    from visloc.eval.queries import load_queries
    from visloc.methods.compact.index import CompactIndexOptions

    if not psis or any(not 0.0 <= s < 1.0 for s in eliminated):
        raise OptionError("--psis needs a value; --eliminate shares must be in [0, 1)")
    table = (config or {}).get("index", config or {})
    options = apply_overrides(
        CompactIndexOptions(), [*config_assignments(table), *(overrides or [])]
    )
    map_data = _load(db, map_name)
    query_list = load_queries(layout, root, layout_options, truth, map_data)
    with progress("compact variants") as bar:
        metrics, section = compact_study(
            map_data,
            query_list,
            report,
            psis=psis,
            eliminated=eliminated,
            options=options,
            progress=bar,
        )
    columns = [
        "variant",
        "kept_pct",
        "precision_at_60_recall",
        "place_accuracy",
        "features",
        "size_vs_plain_pct",
        "matching_ms",
    ]
    return _finish(
        metrics,
        [section],
        report,
        "visloc compact topological map",
        [Table.of(metrics["variants"], columns)],
    )


def map3d(
    db: str,
    map_name: str | None,
    root: Path,
    layout_options: Any,
    report: Path,
    *,
    max_queries: int,
    overrides: list[str] | None,
    progress: ProgressFactory,
) -> Outcome:
    """3D feature map: hit rate of ASIFT, SIFT and a vocabulary, pose errors, pictures."""
    from visloc.eval.map3d import comparison_methods, map3d_study
    from visloc.eval.queries import load_queries

    if max_queries < 1:
        raise OptionError(f"--max-queries must be at least 1, got {max_queries}")
    map_data = _load(db, map_name)
    if not any(i.pose is not None for i in map_data.images):
        raise DatasetError(f"map {map_data.info.name!r} has no poses: build it from RGB-D frames")
    candidates = load_queries("7scenes", root, layout_options, None, map_data)
    metrics, section = map3d_study(
        map_data,
        root,
        candidates,
        report,
        max_queries=max_queries,
        methods=comparison_methods(overrides),
        progress=progress,
    )
    hit = ["hit_rate_overlap_0.25", "view_recall_at_1", "median_latency_ms"]
    pose = [
        "pose_position_error_mean_m",
        "pose_position_error_std_m",
        "pose_position_error_median_m",
        "pose_rotation_error_median_deg",
        "pose_within_0.25m_2deg",
    ]
    tables = [
        Table.of(metrics["hit_rate"], ["method", *hit]),
        Table.of(metrics["pose_errors"], ["method", "estimator", *pose]),
    ]
    return _finish(metrics, [section], report, "visloc 3D feature map", tables)


def focal(data: Path, stride: int, gap: int, until: int | None = None) -> Outcome:
    """The colour camera's focal length from posed RGB-D frames (before ``until``)."""
    from visloc.eval.calibration import focal_study

    metrics = focal_study(data, stride, gap, until)
    return Outcome(
        metrics,
        lines=[
            f"{metrics['pairs']} frame pairs, {metrics['matches']} matches: focal "
            f"{metrics['estimated_focal']:.1f} px (median reprojection "
            f"{metrics['estimated_median_px']:.2f} px) against the shipped "
            f"{metrics['shipped_focal']:.0f} px ({metrics['shipped_median_px']:.2f} px)"
        ],
    )


def track(
    db: str,
    map_name: str | None,
    layout: str,
    root: Path,
    layout_options: Any,
    truth: Path | None,
    report: Path,
    *,
    overrides: list[str] | None,
    distractors: Path | None,
    kidnap: bool,
    per_sequence: bool = False,
    focal: float | None = None,
    progress: ProgressFactory,
) -> Outcome:
    """A query sequence as a stream: tracked beside the same frames judged one by one, the
    kidnapped-camera splice and frames of other buildings inserted (``visloc.eval.track``);
    ``per_sequence``: each run of frames whose names differ only in their last number is a
    stream of its own (ie-tower's clips), without the splice and the insertion; ``focal``:
    the frames' camera (pixels) where a frame's EXIF gives none."""
    from visloc.eval.protocol import evaluate_stream
    from visloc.eval.queries import load_queries
    from visloc.eval.track import (
        TRACK_COLUMNS,
        other_building_frames,
        stream_reports,
        trail_figure,
    )
    from visloc.session import MapSession

    check_focal(focal, "--focal")
    with MapSession(db, map_name) as session:
        tracker = open_tracker(session, overrides, focal=focal)
        map_data = session.data
        query_list = load_queries(layout, root, layout_options, truth, map_data)
        poses = {i.name: i.pose for i in map_data.images}
        # Every input checked before the first frame is searched.
        paths = [] if distractors is None else other_building_frames(distractors)
        if distractors is not None and not paths:
            raise DatasetError(f"no images in {distractors}")
        found = evaluate_stream(
            tracker, query_list, poses, paths, progress, kidnap=kidnap, per_sequence=per_sequence
        )
        single, run = found.single, found.run
        state_bytes = tracker.state.nbytes
        runs = {"tracked": run.outcomes, "single frames": single}
        title = f"{root.name} on map {map_data.info.name}"
        trail = trail_figure(runs, query_list, map_data, report / "trail.png", title)
    done = _query_reports(
        stream_reports("visloc", single, run, found.tracked),
        map_data,
        root,
        report,
        ("run", TRACK_COLUMNS),
        "visloc stream evaluation",
        {"state_bytes": state_bytes},
        [trail],
    )
    if found.stopped is not None:
        raise Interrupted.of(
            found.stopped, kept=f"{len(found.stream)} of {len(query_list)} frames observed before "
            f"the stop, tracked and scored in {report}",
        )  # fmt: skip
    return done
