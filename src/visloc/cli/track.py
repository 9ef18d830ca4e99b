"""visloc track: a stream of frames tracked through a map."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visloc.actions import evaluate
from visloc.actions.track import track as track_action
from visloc.cli.common import DbOption, JsonOption, MapOption, SetOption, bars, emit
from visloc.config import apply_overrides
from visloc.errors import OptionError

TRACK_LAYOUTS = ("sequence", "video", "7scenes", "tum", "rosbag")


def track(
    source: Annotated[
        Path, typer.Argument(help="The frames: a folder in order, a video, 7-Scenes, TUM, a bag.")
    ],
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    layout: Annotated[
        str, typer.Option("--layout", help=f"One of: {', '.join(TRACK_LAYOUTS)}.")
    ] = "sequence",
    stride: Annotated[
        int | None, typer.Option(help="7scenes, tum, video: every N-th frame.")
    ] = None,
    offset: Annotated[int | None, typer.Option(help="7scenes, tum, video: first frame.")] = None,
    fps: Annotated[
        float | None, typer.Option(help="video: frames a second to track (default: every one).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for the per-frame answers.")] = Path(
        "out/track"
    ),
    overrides: SetOption = None,
    as_json: JsonOption = False,
) -> None:
    """Track a stream of frames: an answer per frame (status, place, view, belief, pose)
    from the belief so far, in frames.jsonl, queries.csv/.jsonl and poses.tum.

    ``--set layout.field=value`` sets the layout's options (a ROS bag's
    ``layout.image_topic``), ``--set tracking.field=value`` the tracker's, others the method's.
    """
    if layout not in TRACK_LAYOUTS:
        raise OptionError(f"--layout must be one of {', '.join(TRACK_LAYOUTS)}, got {layout!r}")
    settings = overrides or []
    layout_settings = [a.removeprefix("layout.") for a in settings if a.startswith("layout.")]
    options = evaluate.query_options(layout, {"stride": stride, "offset": offset})
    options = apply_overrides(options, layout_settings)
    outcome = track_action(
        source,
        db,
        map_name,
        layout,
        options,
        out,
        overrides=[a for a in settings if not a.startswith("layout.")],
        progress=bars(not as_json),
        fps=fps,
    )
    emit(outcome, as_json)
