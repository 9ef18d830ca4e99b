"""visloc track: a stream of frames tracked through a map."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visloc.actions import evaluate
from visloc.actions.track import track as track_action
from visloc.cli.common import DbOption, JsonOption, MapOption, SetOption, bars, emit

TRACK_LAYOUTS = ("sequence", "7scenes", "tum")


def track(
    source: Annotated[Path, typer.Argument(help="The frames: a folder in order, 7-Scenes, TUM.")],
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    layout: Annotated[
        str, typer.Option("--layout", help=f"One of: {', '.join(TRACK_LAYOUTS)}.")
    ] = "sequence",
    stride: Annotated[int | None, typer.Option(help="7scenes: every N-th frame.")] = None,
    offset: Annotated[int | None, typer.Option(help="7scenes: first frame.")] = None,
    out: Annotated[Path, typer.Option(help="Folder for the per-frame answers.")] = Path(
        "out/track"
    ),
    overrides: SetOption = None,
    as_json: JsonOption = False,
) -> None:
    """Track a stream of frames: an answer per frame (status, place, view, belief, pose)
    from the belief so far, in frames.jsonl, queries.csv/.jsonl and poses.tum."""
    if layout not in TRACK_LAYOUTS:
        from visloc.errors import OptionError

        raise OptionError(f"--layout must be one of {', '.join(TRACK_LAYOUTS)}, got {layout!r}")
    options = evaluate.query_options(layout, {"stride": stride, "offset": offset})
    outcome = track_action(
        source,
        db,
        map_name,
        layout,
        options,
        out,
        overrides=overrides,
        progress=bars(not as_json),
    )
    emit(outcome, as_json)
