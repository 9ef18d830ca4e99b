"""The visloc command line: map, locate, methods, eval (loo, queries, mapsize, compact), demo.

Exit codes: 0 success; 1 internal error; 2 bad usage or option; 3 unreadable image;
4 missing file, folder or map; 5 database unreachable or bad URL; 6 incompatible map;
7 unusable dataset; 8 query with too few features.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import closing, contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from visloc.config import DEFAULT_METHOD, METHODS, ImageOptions, SiftOptions, get_method
from visloc.engine import LocalExecutor, create_executor
from visloc.errors import InsufficientFeaturesError, VislocError
from visloc.io.datasets import LAYOUTS, SevenScenesOptions, read_dataset
from visloc.mapping.build import FeatureSettings, MapMethodBuilder, build_map
from visloc.store import MapStore
from visloc.types import Localization

app = typer.Typer(
    help="visloc: indoor visual localization. Build a map from images, then locate photos in it.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
map_app = typer.Typer(help="Build and inspect maps.", no_args_is_help=True)
eval_app = typer.Typer(help="Measure localization quality.", no_args_is_help=True)
app.add_typer(map_app, name="map")
app.add_typer(eval_app, name="eval")

console = Console()
err_console = Console(stderr=True)

DbOption = Annotated[str, typer.Option("--db", help="SQLite file path or SQLAlchemy URL.")]
MapOption = Annotated[str | None, typer.Option("--map", help="Map name (default: the only one).")]
MethodOption = Annotated[str, typer.Option("--method", help=f"One of: {', '.join(METHODS)}.")]
SetOption = Annotated[
    list[str] | None, typer.Option("--set", help="Override an option: section.field=value.")
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
WorkersOption = Annotated[int, typer.Option("--workers", help="Worker threads (0 = per CPU).")]


def data_root() -> Path:
    """Where the shared data lives: $VISLOC_DATA, default ../shared/data."""
    return Path(os.environ.get("VISLOC_DATA", "../shared/data"))


@contextmanager
def progress_bar(description: str, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar on stderr, as a (done, total) callback.

    The bar appears on the first update, so work that fails before it starts prints only its
    error line.
    """
    state: dict[str, Any] = {}

    def update(done: int, total: int) -> None:
        if not enabled:
            return
        if "progress" not in state:
            progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=err_console,
            )
            progress.start()
            state["progress"], state["task"] = progress, progress.add_task(description)
        state["progress"].update(state["task"], completed=done, total=total)

    try:
        yield update
    finally:
        if "progress" in state:
            state["progress"].stop()


def _print_json(data: Any) -> None:
    sys.stdout.write(json.dumps(data, indent=2, default=str) + "\n")


# -- map ------------------------------------------------------------------------------------


@map_app.command("build")
def map_build(
    data: Annotated[Path, typer.Argument(help="Dataset folder.")],
    db: DbOption = "visloc.db",
    layout: Annotated[str, typer.Option(help=f"One of: {', '.join(LAYOUTS)}.")] = "folders",
    name: Annotated[str | None, typer.Option(help="Map name (default: folder name).")] = None,
    group: Annotated[int, typer.Option(help="sequence: consecutive images per place.")] = 1,
    stride: Annotated[int, typer.Option(help="7scenes: take every N-th frame.")] = 1,
    offset: Annotated[int, typer.Option(help="7scenes: first frame taken.")] = 0,
    until: Annotated[
        int | None, typer.Option(help="7scenes: stop before this frame (default: the end).")
    ] = None,
    places: Annotated[int, typer.Option(help="7scenes: number of places to derive.")] = 10,
    ignore_poses: Annotated[
        bool, typer.Option(help="7scenes: estimate poses by registering the scans.")
    ] = False,
    focal: Annotated[
        float | None, typer.Option(help="7scenes: focal length in pixels (visloc eval focal).")
    ] = None,
    heading_weight: Annotated[
        float, typer.Option(help="7scenes: metres per unit of viewing direction.")
    ] = 1.0,
    n_features: Annotated[int, typer.Option(help="SIFT features per image (0 = all).")] = 0,
    contrast_threshold: Annotated[float, typer.Option(help="SIFT contrast threshold.")] = 0.04,
    max_side: Annotated[int, typer.Option(help="Scale images down to this longer side.")] = 1024,
    min_features: Annotated[int, typer.Option(help="Skip images with fewer features.")] = 25,
    method: Annotated[
        str | None,
        typer.Option("--method", help="Also build this method's index (e.g. hierarchical)."),
    ] = None,
    overrides: SetOption = None,
    replace: Annotated[bool, typer.Option(help="Rebuild a map of the same name.")] = False,
    skip_bad: Annotated[
        bool, typer.Option(help="List unreadable images instead of failing.")
    ] = False,
    workers: WorkersOption = 0,
    executor_kind: Annotated[
        str, typer.Option("--executor", help="Where feature extraction runs: local or ray.")
    ] = "local",
    ray_address: Annotated[
        str | None, typer.Option(help="--executor ray: the cluster (default: start one here).")
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Build a map from a dataset folder into the database (one transaction)."""
    dataset = read_dataset(
        data,
        layout,
        group=group,  # type: ignore[arg-type]
        seven_scenes=SevenScenesOptions(
            stride, offset, places, heading_weight, ignore_poses, focal, until
        ),
    )
    settings = FeatureSettings(
        image=ImageOptions(max_side=max_side),
        sift=SiftOptions(
            n_features=n_features, contrast_threshold=contrast_threshold, min_features=min_features
        ),
    )
    builder = map_builder(method, overrides or [])
    map_name = name or data.resolve().name
    with (
        closing(create_executor(executor_kind, workers, ray_address)) as executor,
        MapStore.open(db, create=True) as store,
        progress_bar(f"features of {len(dataset.images)} images", not as_json) as progress,
        progress_bar("method index", not as_json) as artefact_progress,
    ):
        summary = build_map(
            dataset,
            store,
            executor,
            name=map_name,
            settings=settings,
            replace=replace,
            skip_bad_images=skip_bad,
            progress=progress,
            builder=builder,
            artefact_progress=artefact_progress,
        )
    if as_json:
        _print_json(summary.to_dict())
        return
    console.print(
        f"map [bold]{summary.map_name}[/]: {summary.places} places, {summary.edges} edges, "
        f"{summary.images} images, {summary.features} features, {len(summary.skipped)} skipped, "
        f"{summary.seconds:.1f} s"
    )
    if summary.registration is not None:
        reg = summary.registration
        line = (
            f"  registered {reg['scans']} scans: {reg['odometry_links']} links, "
            f"{len(reg['failed_links'])} failed, {reg['loop_closures']} loop closures"
        )
        if "error" in reg:
            line += (
                f"; trajectory error against the recorded poses: RMSE "
                f"{reg['odometry_error']['ate_rmse_m']:.3f} m without the pose graph, "
                f"{reg['error']['ate_rmse_m']:.3f} m with it"
            )
        console.print(line)
    for item in summary.skipped:
        console.print(f"  skipped {item['image']}: {item['reason']}")
    if summary.empty_places:
        console.print(f"  places left without images: {', '.join(summary.empty_places)}")


def map_builder(method: str | None, overrides: list[str]) -> MapMethodBuilder | None:
    """The build-side hooks of a method, with ``--set`` overrides of its build options."""
    from visloc.config import apply_overrides
    from visloc.errors import OptionError

    if method is None or get_method(method).localizer == "node-matching":
        if overrides:
            raise OptionError("--set on map build needs a --method that has build options")
        return None
    if get_method(method).localizer == "hierarchical":
        from visloc.mapping.hierarchical import HierarchicalBuildOptions, HierarchicalMapBuilder

        return HierarchicalMapBuilder(apply_overrides(HierarchicalBuildOptions(), overrides))
    if get_method(method).localizer == "compact-topological":
        from visloc.mapping.compact import CompactBuildOptions, CompactMapBuilder

        return CompactMapBuilder(apply_overrides(CompactBuildOptions(), overrides))
    raise OptionError(f"method {method!r} has no map-building step")


@map_app.command("info")
def map_info(
    db: DbOption = "visloc.db", map_name: MapOption = None, as_json: JsonOption = False
) -> None:
    """Describe the maps in a database."""
    with MapStore.open(db) as store:
        infos = [store.map_info(map_name)] if map_name else store.list_maps()
    if as_json:
        _print_json([vars(i) for i in infos])
        return
    table = Table("map", "layout", "places", "edges", "images", "features", "created")
    for i in infos:
        table.add_row(
            i.name,
            i.layout,
            str(i.n_places),
            str(i.n_edges),
            str(i.n_images),
            str(i.n_features),
            i.created_at,
        )
    console.print(table)


@map_app.command("delete")
def map_delete(
    map_name: Annotated[str, typer.Argument(help="Map to remove.")], db: DbOption = "visloc.db"
) -> None:
    """Remove a map and everything it owns."""
    with MapStore.open(db) as store:
        store.delete_map(map_name)
    console.print(f"deleted map {map_name}")


# -- locate ---------------------------------------------------------------------------------


@app.command("methods")
def methods(as_json: JsonOption = False) -> None:
    """List the localization methods and every option they use."""
    if as_json:
        _print_json({name: m.to_dict() for name, m in METHODS.items()})
        return
    for name, m in METHODS.items():
        default = " (default)" if name == DEFAULT_METHOD else ""
        console.print(f"[bold]{name}[/]{default}: {m.description}")
        options = m.to_dict()
        console.print("  " + json.dumps({k: options[k] for k in ("matching", "decision")}))


def print_localization(result: Localization) -> None:
    """A readable rendering of one answer."""
    colour = {"localized": "green", "uncertain": "yellow"}.get(result.status, "red")
    console.print(
        f"[bold {colour}]{result.status}[/] ({result.method}, {result.n_features} features)"
    )
    if result.place is not None:
        console.print(f"  place {result.place}, image {result.image}, score {result.score:g}")
    if result.position is not None:
        console.print(
            "  position of the matched view: "
            + ", ".join(f"{v:.3f}" for v in result.position)
            + " m"
        )
    if result.reason:
        console.print(f"  {result.reason}")
    if result.candidates:
        table = Table("rank", "score", "fwd", "rev", "image", "place")
        for rank, c in enumerate(result.candidates, start=1):
            table.add_row(
                str(rank), f"{c.score:g}", str(c.forward), str(c.reverse), c.image, c.place
            )
        console.print(table)
    console.print("  " + ", ".join(f"{k} {v:.1f}" for k, v in result.timings.items()))


@app.command("locate")
def locate(
    image: Annotated[Path, typer.Argument(help="Query image.")],
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: MethodOption = DEFAULT_METHOD,
    overrides: SetOption = None,
    codebook: Annotated[
        bool, typer.Option(help="compact-topological: match codewords, not keypoints.")
    ] = False,
    focal: Annotated[
        float | None,
        typer.Option(help="Query camera's focal length in pixels (default: EXIF, if any)."),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Locate one image in a map. Exits 8 when the image has too few features.

    Metric methods use the query's camera: --focal, else the EXIF focal length, else
    asift.unknown_camera decides (the map's camera, or estimate the focal length).
    """
    from visloc.io.images import check_focal, decode_query, read_image_bytes
    from visloc.methods import create_localizer

    check_focal(focal, "--focal")
    config = get_method(
        method, [*(overrides or []), *(["compact.codebook=true"] if codebook else [])]
    )
    with MapStore.open(db) as store:
        map_data = store.load_map(map_name)
    localizer = create_localizer(config)
    try:
        localizer.prepare(map_data)
        rgb, camera = decode_query(
            read_image_bytes(image),
            name=str(image),
            max_pixels=localizer.settings.image.max_pixels,
            focal=focal,
        )
        result = localizer.locate(rgb, camera)
    finally:
        localizer.close()
    if as_json:
        _print_json(result.to_dict())
    else:
        print_localization(result)
    if result.status == "insufficient_features":
        raise InsufficientFeaturesError(result.reason or "too few features")


# -- eval -----------------------------------------------------------------------------------

ReportOption = Annotated[Path, typer.Option("--report", help="Folder for PNGs and report.html.")]
QueriesOption = Annotated[Path, typer.Option(help="Folder of query images (or a 7-Scenes folder).")]
TruthOption = Annotated[Path | None, typer.Option(help="Ground truth CSV query,matching_refs.")]
QueryLayoutOption = Annotated[
    str, typer.Option("--layout", help="'folder' with --truth, or '7scenes' (truth from poses).")
]
StrideOption = Annotated[int, typer.Option(help="7scenes: every N-th frame.")]
OffsetOption = Annotated[int, typer.Option(help="7scenes: first frame.")]


def _finish(
    metrics: dict[str, Any], sections: list, report: Path, title: str, as_json: bool
) -> None:
    from visloc.eval.report import write_report

    page = write_report(report, title, sections, metrics)
    if as_json:
        _print_json(metrics)
    else:
        err_console.print(f"report: {page}")


@eval_app.command("loo")
def eval_loo(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: MethodOption = "thesis-sift",
    overrides: SetOption = None,
    max_images: Annotated[int | None, typer.Option(help="Evenly sample this many images.")] = None,
    report: ReportOption = Path("out/loo"),
    workers: WorkersOption = 0,
    as_json: JsonOption = False,
) -> None:
    """Leave-one-out: every image held out in turn; sum, max and 2·min scores compared."""
    from visloc.eval.studies import loo_study

    config = get_method(method, overrides)
    with MapStore.open(db) as store:
        map_data = store.load_map(map_name)
    with LocalExecutor(workers) as executor, progress_bar("leave-one-out", not as_json) as bar:
        metrics, section = loo_study(
            map_data, config, executor, report, max_images=max_images, progress=bar
        )
    if not as_json:
        table = Table("score", "accuracy", "error %", "AUC")
        for s, m in metrics["scores"].items():
            table.add_row(s, f"{m['accuracy']:.3f}", f"{m['error_pct']:.1f}", f"{m['auc']:.3f}")
        console.print(table)
        for s, m in metrics["scores"].items():
            rows = Table("place", "images", "misclassified", "error %", title=f"score {s}")
            for r in m["per_place"]:
                rows.add_row(
                    r["place"], str(r["images"]), str(r["misclassified"]), f"{r['error_pct']:.1f}"
                )
            console.print(rows)
    _finish(metrics, [section], report, "visloc leave-one-out", as_json)


@eval_app.command("mapsize")
def eval_mapsize(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: MethodOption = "thesis-sift",
    overrides: SetOption = None,
    budgets: Annotated[
        str, typer.Option(help="Features kept per image, comma separated.")
    ] = "25,50,100,200,400,800",
    max_images: Annotated[int | None, typer.Option(help="Evenly sample this many images.")] = None,
    report: ReportOption = Path("out/mapsize"),
    workers: WorkersOption = 0,
    as_json: JsonOption = False,
) -> None:
    """Error rate and localization time against the number of features per place."""
    from visloc.errors import OptionError
    from visloc.eval.studies import mapsize_study

    try:
        sizes = [int(b) for b in budgets.split(",") if b.strip()]
    except ValueError as exc:
        raise OptionError(f"--budgets expects whole numbers, got {budgets!r}") from exc
    config = get_method(method, overrides)
    with MapStore.open(db) as store:
        map_data = store.load_map(map_name)
    with LocalExecutor(workers) as executor, progress_bar("feature budgets", not as_json) as bar:
        metrics, section = mapsize_study(
            map_data, config, executor, report, budgets=sizes, max_images=max_images, progress=bar
        )
    if not as_json:
        table = Table("features/image", "features/place", "error %", "ms/query")
        for r in metrics["rows"]:
            table.add_row(
                str(r["features_per_image"]),
                f"{r['mean_features_per_place']:.0f}",
                f"{r['error_pct']:.1f}",
                f"{r['ms_per_query']:.1f}",
            )
        console.print(table)
    _finish(metrics, [section], report, "visloc map size", as_json)


@eval_app.command("queries")
def eval_queries(
    queries: QueriesOption,
    db: DbOption = "visloc.db",
    truth: TruthOption = None,
    layout: QueryLayoutOption = "folder",
    stride: StrideOption = 1,
    offset: OffsetOption = 0,
    map_name: MapOption = None,
    method: Annotated[
        list[str] | None, typer.Option("--method", help="Method(s) to compare.")
    ] = None,
    overrides: SetOption = None,
    report: ReportOption = Path("out/queries"),
    as_json: JsonOption = False,
) -> None:
    """Locate a query set with ground truth: recall@1/@5, precision/recall, latency."""
    from visloc.eval.studies import queries_section, run_methods
    from visloc.methods.base import map_bytes_needed

    with MapStore.open(db) as store:
        map_data = store.load_map(map_name)
        stored = store.stored_bytes(map_data.info.name)
    query_list = load_queries(queries, truth, layout, stride, offset, map_data)
    configs = [get_method(name, overrides) for name in method or [DEFAULT_METHOD, "thesis-sift"]]
    reports = run_methods(
        map_data, query_list, configs, lambda label: progress_bar(label, not as_json)
    )
    for run, config in zip(reports, configs, strict=True):
        run.metrics["map_bytes"] = map_bytes_needed(config, stored)
    metrics = {
        "map": map_data.info.name,
        "queries": str(queries),
        "methods": {r.method: r.metrics for r in reports},
    }
    if not as_json:
        keys = [
            "recall_at_1",
            "recall_at_5",
            "uncertain_share",
            "precision_when_localized",
            "median_latency_ms",
        ]
        table = Table("method", *keys)
        for r in reports:
            table.add_row(r.method, *(_cell(r.metrics.get(k)) for k in keys))
        console.print(table)
    section = queries_section(reports, report, queries.name or "queries", map_data)
    _finish(metrics, [section], report, "visloc query evaluation", as_json)


def load_queries(
    queries: Path, truth: Path | None, layout: str, stride: int, offset: int, map_data: Any
) -> list:
    """Queries with their ground truth: a folder and a truth CSV, or 7-Scenes frames."""
    from visloc.errors import OptionError
    from visloc.eval.queries import queries_from_7scenes, queries_from_truth_csv

    if layout == "7scenes":
        return queries_from_7scenes(queries, SevenScenesOptions(stride, offset), map_data)
    if layout == "folder":
        if truth is None:
            raise OptionError("--truth FILE is needed with --layout folder")
        return queries_from_truth_csv(queries, truth)
    raise OptionError(f"--layout must be 'folder' or '7scenes', got {layout!r}")


@eval_app.command("compact")
def eval_compact(
    queries: QueriesOption,
    db: DbOption = "visloc.db",
    truth: TruthOption = None,
    layout: QueryLayoutOption = "folder",
    stride: StrideOption = 1,
    offset: OffsetOption = 0,
    map_name: MapOption = None,
    psis: Annotated[
        str, typer.Option(help="Category counts Ψ to compare.")
    ] = "100,500,1000,1512,2000",
    eliminate: Annotated[str, typer.Option(help="Shares eliminated to sweep.")] = "0.2,0.4,0.6,0.8",
    overrides: SetOption = None,
    report: ReportOption = Path("out/compact"),
    as_json: JsonOption = False,
) -> None:
    """Compact map variants: precision at 60 % recall, accuracy, map size, time (Table 1)."""
    from visloc.config import apply_overrides
    from visloc.errors import OptionError
    from visloc.eval.compact import compact_study
    from visloc.mapping.compact import CompactBuildOptions

    try:
        psi_list = [int(v) for v in psis.split(",") if v.strip()]
        shares = [float(v) for v in eliminate.split(",") if v.strip()]
    except ValueError as exc:
        raise OptionError(f"--psis and --eliminate take comma-separated numbers: {exc}") from exc
    if not psi_list or any(not 0.0 <= s < 1.0 for s in shares):
        raise OptionError("--psis needs a value; --eliminate shares must be in [0, 1)")
    options = apply_overrides(CompactBuildOptions(), overrides or [])
    with MapStore.open(db) as store:
        map_data = store.load_map(map_name)
    query_list = load_queries(queries, truth, layout, stride, offset, map_data)
    with progress_bar("compact variants", not as_json) as bar:
        metrics, section = compact_study(
            map_data,
            query_list,
            report,
            psis=psi_list,
            eliminated=shares,
            options=options,
            progress=bar,
        )
    if not as_json:
        table = Table("variant", "kept %", "P@60%R", "place acc", "features", "size %", "match ms")
        for r in metrics["variants"]:
            table.add_row(
                r["variant"],
                f"{r['kept_pct']:.1f}",
                f"{r['precision_at_60_recall']:.3f}",
                _cell(r["place_accuracy"]),
                str(r["features"]),
                f"{r['size_vs_plain_pct']:.1f}",
                f"{r['matching_ms']:.1f}",
            )
        console.print(table)
    _finish(metrics, [section], report, "visloc compact topological map", as_json)


@eval_app.command("map3d")
def eval_map3d(
    queries: Annotated[Path, typer.Argument(help="The 7-Scenes folder the map was built from.")],
    db: DbOption = "visloc.db",
    stride: Annotated[int, typer.Option(help="Candidate queries: every N-th frame.")] = 4,
    offset: Annotated[int, typer.Option(help="Candidate queries: first frame.")] = 2,
    max_queries: Annotated[
        int, typer.Option(help="Queries kept, spread over the angle to the map.")
    ] = 40,
    map_name: MapOption = None,
    overrides: SetOption = None,
    report: ReportOption = Path("out/map3d"),
    as_json: JsonOption = False,
) -> None:
    """3D feature map: hit rate of ASIFT, SIFT and a vocabulary, pose errors, pictures."""
    from visloc.errors import OptionError
    from visloc.eval.map3d import comparison_methods, map3d_study

    if max_queries < 1:
        raise OptionError(f"--max-queries must be at least 1, got {max_queries}")
    with MapStore.open(db) as store:
        map_data = store.load_map(map_name)
    candidates = load_queries(queries, None, "7scenes", stride, offset, map_data)
    metrics, section = map3d_study(
        map_data,
        queries,
        candidates,
        report,
        max_queries=max_queries,
        methods=comparison_methods(overrides),
        progress=lambda label: progress_bar(label, not as_json),
    )
    if not as_json:
        keys = ["hit_rate_overlap_0.25", "view_recall_at_1", "median_latency_ms"]
        table = Table("method", *keys)
        for row in metrics["hit_rate"]:
            table.add_row(row["method"], *(_cell(row.get(k)) for k in keys))
        console.print(table)
        table = Table("method", "estimator", "mean m", "std m", "median m", "median °", "≤0.25m,2°")
        for row in metrics["pose_errors"]:
            table.add_row(
                row["method"],
                row["estimator"],
                *(
                    _cell(row.get(k))
                    for k in (
                        "pose_position_error_mean_m",
                        "pose_position_error_std_m",
                        "pose_position_error_median_m",
                        "pose_rotation_error_median_deg",
                        "pose_within_0.25m_2deg",
                    )
                ),
            )
        console.print(table)
    _finish(metrics, [section], report, "visloc 3D feature map", as_json)


@eval_app.command("focal")
def eval_focal(
    data: Annotated[Path, typer.Argument(help="7-Scenes folder.")],
    stride: Annotated[int, typer.Option(help="Every N-th frame starts a pair.")] = 40,
    gap: Annotated[int, typer.Option(help="Frames between the two of a pair.")] = 10,
    as_json: JsonOption = False,
) -> None:
    """Estimate the colour camera's focal length from posed RGB-D frames."""
    from visloc.eval.calibration import focal_study

    metrics = focal_study(data, stride, gap)
    if as_json:
        _print_json(metrics)
        return
    console.print(
        f"{metrics['pairs']} frame pairs, {metrics['matches']} matches: focal "
        f"{metrics['estimated_focal']:.1f} px (median reprojection "
        f"{metrics['estimated_median_px']:.2f} px) against the shipped "
        f"{metrics['shipped_focal']:.0f} px ({metrics['shipped_median_px']:.2f} px)"
    )


def _cell(value: Any) -> str:
    return f"{value:.3f}" if isinstance(value, float) else str(value)


# -- demo -----------------------------------------------------------------------------------


@app.command("serve")
def serve(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: MethodOption = DEFAULT_METHOD,
    overrides: SetOption = None,
    host: Annotated[str, typer.Option(help="Interface to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
) -> None:
    """Serve localization over HTTP: POST /locate (multipart 'image'), GET /health, GET /."""
    import uvicorn

    from visloc.errors import OptionError
    from visloc.service.app import LocalizationService, create_app

    if not 0 < port < 65536:
        raise OptionError(f"--port must be in 1-65535, got {port}")
    service = LocalizationService(db, map_name, method, overrides)
    err_console.print(
        f"serving map {service.map_data.info.name!r} ({method}) on http://{host}:{port}"
    )
    uvicorn.run(create_app(service), host=host, port=port, log_level="warning")


@app.command("demo")
def demo(
    data: Annotated[
        Path | None, typer.Option(help="Data folder (default $VISLOC_DATA or ../shared/data).")
    ] = None,
    db: DbOption = "out/demo.db",
    report: ReportOption = Path("out/demo"),
) -> None:
    """Build a 7-Scenes map, locate held-out frames against the truth, write the HTML report."""
    from visloc.demo import run_demo

    run_demo(data or data_root(), db, report, console, progress_bar)


def _is_usage_error(exc: Exception) -> bool:
    # Usage errors are click's ClickException; recent Typer vendors its own click, so both are
    # recognised by what they carry (Typer's are TyperExceptions) rather than by importing click.
    usage_kinds: tuple[type, ...] = (typer.TyperException,)
    try:
        import click

        usage_kinds += (click.ClickException,)
    except ImportError:
        pass
    return isinstance(exc, usage_kinds) and hasattr(exc, "show") and hasattr(exc, "exit_code")


def main() -> None:
    """Console entry point: user errors become one line on stderr and a documented exit code."""
    try:
        code = app(standalone_mode=False)
    except VislocError as exc:
        err_console.print(f"[red]error:[/] {exc}", highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        err_console.print("aborted")
        sys.exit(130)
    except Exception as exc:
        if _is_usage_error(exc):
            exc.show()  # type: ignore[attr-defined]
            sys.exit(exc.exit_code)  # type: ignore[attr-defined]
        if os.environ.get("VISLOC_DEBUG"):
            raise
        err_console.print(
            f"[red]internal error:[/] {type(exc).__name__}: {exc} "
            "(set VISLOC_DEBUG=1 for a traceback)",
            highlight=False,
            soft_wrap=True,
        )
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)
