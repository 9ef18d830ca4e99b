"""visloc locate and visloc methods."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visloc.actions import locate as actions
from visloc.cli.common import (
    ConfigOption,
    DbOption,
    JsonOption,
    MapOption,
    SetOption,
    config_of,
    emit,
)
from visloc.errors import InsufficientFeaturesError
from visloc.methods import DEFAULT_METHOD, methods


def locate(
    image: Annotated[Path, typer.Argument(help="Query image.")],
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: Annotated[
        str, typer.Option("--method", help=f"One of: {', '.join(methods())}.")
    ] = DEFAULT_METHOD,
    overrides: SetOption = None,
    config: ConfigOption = None,
    codebook: Annotated[
        bool, typer.Option(help="compact-topological: match codewords (compact.codebook).")
    ] = False,
    focal: Annotated[
        float | None,
        typer.Option(help="Query camera's focal length in pixels (default: EXIF, if any)."),
    ] = None,
    poses_out: Annotated[
        Path | None,
        typer.Option(help="Folder to write the answer to as queries.csv/.jsonl, TUM, COLMAP."),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Locate one image in a map. Exits 8 when the image has too few features.

    Metric methods use the query's camera: --focal, else the EXIF focal length, else the
    method decides (the map's camera, or estimate the focal length).
    """
    assignments = [*(["compact.codebook=true"] if codebook else []), *(overrides or [])]
    result = actions.locate(
        image, db, map_name, method, overrides=assignments, config=config_of(config), focal=focal
    )
    if poses_out is not None:
        from visloc.eval.poses_out import outcome_of, write_poses

        write_poses([outcome_of(image.name, result)], poses_out)
    emit(actions.describe(result), as_json)
    if result.status == "insufficient_features":
        raise InsufficientFeaturesError(result.reason or "too few features")


def list_methods(as_json: JsonOption = False) -> None:
    """List the localization methods and every option they use."""
    emit(actions.list_methods(), as_json)
