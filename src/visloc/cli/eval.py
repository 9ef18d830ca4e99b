"""visloc eval: loo, mapsize, queries, track, compact, map3d, focal."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visloc.actions import evaluate
from visloc.cli.common import (
    ConfigOption,
    DbOption,
    JsonOption,
    MapOption,
    PlaceColumnOption,
    ReportOption,
    SetOption,
    WorkersOption,
    bars,
    config_of,
    emit,
)
from visloc.io.layouts import READERS
from visloc.methods import DEFAULT_METHOD, configure

app = typer.Typer(help="Measure localization quality.", no_args_is_help=True)

NodeMethodOption = Annotated[
    str, typer.Option("--method", help="A node-matching method (thesis-sift, visloc-exhaustive).")
]
MaxImagesOption = Annotated[int | None, typer.Option(help="Evenly sample this many images.")]
QueriesOption = Annotated[
    Path, typer.Option(help="Query images: a folder, a 7-Scenes folder, a video, ...")
]
TruthOption = Annotated[
    Path | None, typer.Option(help="Ground truth CSV query,matching_refs (sequence, folders).")
]
QueryLayoutOption = Annotated[
    str,
    typer.Option(
        "--layout",
        help=f"Query layout: {', '.join(READERS)} ('folder' = sequence with --truth).",
    ),
]
StrideOption = Annotated[int | None, typer.Option(help="7scenes, tum, video: every N-th frame.")]
IndexFileOption = Annotated[
    str | None, typer.Option("--index", help="csv: the CSV file (default: --queries itself).")
]
OffsetOption = Annotated[int | None, typer.Option(help="7scenes, tum, video: first frame.")]
FocalOption = Annotated[
    float | None,
    typer.Option(
        help="The queries' focal length, pixels (default: EXIF in track, else the map's)."
    ),
]
EverySecondsOption = Annotated[
    float | None, typer.Option(help="video: a frame every this many seconds (not --stride).")
]


@app.command("loo")
def loo(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: NodeMethodOption = "thesis-sift",
    overrides: SetOption = None,
    config: ConfigOption = None,
    max_images: MaxImagesOption = None,
    report: ReportOption = Path("out/loo"),
    workers: WorkersOption = 0,
    as_json: JsonOption = False,
) -> None:
    """Leave-one-out: every image held out in turn; sum, max and 2·min scores compared."""
    chosen = configure(method, overrides, config_of(config))
    outcome = evaluate.loo(
        db,
        map_name,
        chosen,
        report,
        max_images=max_images,
        workers=workers,
        progress=bars(not as_json),
    )
    emit(outcome, as_json)


@app.command("mapsize")
def mapsize(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: NodeMethodOption = "thesis-sift",
    overrides: SetOption = None,
    config: ConfigOption = None,
    budgets: Annotated[
        str, typer.Option(help="Features kept per image, comma separated.")
    ] = "25,50,100,200,400,800",
    max_images: MaxImagesOption = None,
    report: ReportOption = Path("out/mapsize"),
    workers: WorkersOption = 0,
    as_json: JsonOption = False,
) -> None:
    """Error rate and localization time against the number of features per place."""
    sizes = evaluate.parse_numbers(budgets, int, "--budgets")
    chosen = configure(method, overrides, config_of(config))
    outcome = evaluate.mapsize(
        db,
        map_name,
        chosen,
        report,
        budgets=sizes,
        max_images=max_images,
        workers=workers,
        progress=bars(not as_json),
    )
    emit(outcome, as_json)


@app.command("queries")
def queries(
    queries: QueriesOption,
    db: DbOption = "visloc.db",
    truth: TruthOption = None,
    layout: QueryLayoutOption = "folder",
    stride: StrideOption = None,
    offset: OffsetOption = None,
    every_seconds: EverySecondsOption = None,
    index_file: IndexFileOption = None,
    place_column: PlaceColumnOption = None,
    map_name: MapOption = None,
    method: Annotated[
        list[str] | None, typer.Option("--method", help="Method(s) to compare.")
    ] = None,
    overrides: SetOption = None,
    config: ConfigOption = None,
    focal: FocalOption = None,
    report: ReportOption = Path("out/queries"),
    as_json: JsonOption = False,
) -> None:
    """Locate a query set with ground truth: recall@1/@5, precision/recall, latency."""
    options = evaluate.query_options(
        layout,
        {
            "stride": stride,
            "offset": offset,
            "every_seconds": every_seconds,
            "index": index_file,
            "place_column": place_column,
        },
    )
    outcome = evaluate.queries(
        db,
        map_name,
        method or [DEFAULT_METHOD, "thesis-sift"],
        layout,
        queries,
        options,
        truth,
        report,
        overrides=overrides,
        config=config_of(config),
        progress=bars(not as_json),
        focal=focal,
    )
    emit(outcome, as_json)


@app.command("track")
def track(
    queries: QueriesOption,
    db: DbOption = "visloc.db",
    truth: TruthOption = None,
    layout: QueryLayoutOption = "folder",
    stride: StrideOption = None,
    offset: OffsetOption = None,
    every_seconds: EverySecondsOption = None,
    index_file: IndexFileOption = None,
    place_column: PlaceColumnOption = None,
    map_name: MapOption = None,
    overrides: SetOption = None,
    distractors: Annotated[
        Path | None,
        typer.Option(help="Images of other buildings: 30 of them inserted mid-stream."),
    ] = None,
    kidnap: Annotated[
        bool, typer.Option(help="Also the kidnapped camera: the first third, then the last.")
    ] = True,
    per_sequence: Annotated[
        bool,
        typer.Option(help="Each run of frames named alike but for a number is its own stream."),
    ] = False,
    focal: FocalOption = None,
    report: ReportOption = Path("out/eval-track"),
    as_json: JsonOption = False,
) -> None:
    """A query sequence as a stream: tracked frame by frame beside single frames.

    ``--set tracking.field=value`` changes the tracker (``visloc methods`` lists its options
    under ``tracking``); other ``--set`` values go to the default method.
    """
    options = evaluate.query_options(
        layout,
        {
            "stride": stride,
            "offset": offset,
            "every_seconds": every_seconds,
            "index": index_file,
            "place_column": place_column,
        },
    )
    outcome = evaluate.track(
        db,
        map_name,
        layout,
        queries,
        options,
        truth,
        report,
        overrides=overrides,
        distractors=distractors,
        kidnap=kidnap,
        per_sequence=per_sequence,
        focal=focal,
        progress=bars(not as_json),
    )
    emit(outcome, as_json)


@app.command("compact")
def compact(
    queries: QueriesOption,
    db: DbOption = "visloc.db",
    truth: TruthOption = None,
    layout: QueryLayoutOption = "folder",
    stride: StrideOption = None,
    offset: OffsetOption = None,
    map_name: MapOption = None,
    psis: Annotated[
        str, typer.Option(help="Category counts Ψ to compare.")
    ] = "100,500,1000,1512,2000",
    eliminate: Annotated[str, typer.Option(help="Shares eliminated to sweep.")] = "0.2,0.4,0.6,0.8",
    overrides: SetOption = None,
    config: ConfigOption = None,
    report: ReportOption = Path("out/compact"),
    as_json: JsonOption = False,
) -> None:
    """Compact map variants: precision at 60 % recall, accuracy, map size, time (Table 1).

    ``--set`` changes the compact index options (n_categories, keep_fraction, ...).
    """
    options = evaluate.query_options(layout, {"stride": stride, "offset": offset})
    outcome = evaluate.compact(
        db,
        map_name,
        layout,
        queries,
        options,
        truth,
        report,
        psis=evaluate.parse_numbers(psis, int, "--psis"),
        eliminated=evaluate.parse_numbers(eliminate, float, "--eliminate"),
        overrides=overrides,
        config=config_of(config),
        progress=bars(not as_json),
    )
    emit(outcome, as_json)


@app.command("map3d")
def map3d(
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
    options = evaluate.query_options("7scenes", {"stride": stride, "offset": offset})
    outcome = evaluate.map3d(
        db,
        map_name,
        queries,
        options,
        report,
        max_queries=max_queries,
        overrides=overrides,
        progress=bars(not as_json),
    )
    emit(outcome, as_json)


@app.command("focal")
def focal(
    data: Annotated[Path, typer.Argument(help="7-Scenes folder.")],
    stride: Annotated[int, typer.Option(help="Every N-th frame starts a pair.")] = 40,
    gap: Annotated[int, typer.Option(help="Frames between the two of a pair.")] = 10,
    until: Annotated[
        int | None, typer.Option(help="Only frames before this one (a map's own frames).")
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Estimate the colour camera's focal length from posed RGB-D frames."""
    emit(evaluate.focal(data, stride, gap, until), as_json)
