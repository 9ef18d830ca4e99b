"""visloc map: build, index, add, remove, info, delete."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visloc.actions import maps
from visloc.cli.common import (
    ConfigOption,
    CsvIndexOption,
    DbOption,
    GroupOption,
    JsonOption,
    MapOption,
    PlaceColumnOption,
    SetOption,
    SkipBadOption,
    WorkersOption,
    config_of,
    emit,
    progress_bar,
)
from visloc.io.layouts import READERS

LayoutOption = Annotated[str, typer.Option(help=f"One of: {', '.join(READERS)}.")]

app = typer.Typer(help="Build, index and inspect maps.", no_args_is_help=True)


@app.command("build")
def build(
    data: Annotated[Path, typer.Argument(help="Dataset folder (a video file: --layout video).")],
    db: DbOption = "visloc.db",
    layout: LayoutOption = "folders",
    name: Annotated[str | None, typer.Option(help="Map name (default: folder name).")] = None,
    group: GroupOption = None,
    stride: Annotated[
        int | None, typer.Option(help="7scenes, tum, video: take every N-th frame.")
    ] = None,
    offset: Annotated[int | None, typer.Option(help="7scenes, tum, video: first frame.")] = None,
    every_seconds: Annotated[
        float | None, typer.Option(help="video: a frame every this many seconds (not --stride).")
    ] = None,
    until: Annotated[
        int | None, typer.Option(help="7scenes: stop before this frame (default: the end).")
    ] = None,
    places: Annotated[
        int | None, typer.Option(help="Places derived from poses (places.n_places).")
    ] = None,
    ignore_poses: Annotated[
        bool | None, typer.Option(help="7scenes: estimate poses by registering the scans.")
    ] = None,
    focal: Annotated[
        float | None,
        typer.Option(help="7scenes, tum, video: focal length in pixels (visloc eval focal)."),
    ] = None,
    camera: Annotated[
        Path | None, typer.Option(help="video: the camera's K (3x3 text, or JSON fx fy cx cy).")
    ] = None,
    heading_weight: Annotated[
        float | None, typer.Option(help="Metres per unit of viewing direction (poses).")
    ] = None,
    index_file: CsvIndexOption = None,
    place_column: PlaceColumnOption = None,
    n_features: Annotated[
        int | None, typer.Option(help="SIFT features per image (0 = all).")
    ] = None,
    contrast_threshold: Annotated[
        float | None, typer.Option(help="SIFT contrast threshold.")
    ] = None,
    max_side: Annotated[
        int | None, typer.Option(help="Scale images down to this longer side.")
    ] = None,
    min_features: Annotated[
        int | None, typer.Option(help="Skip images with fewer features.")
    ] = None,
    image_topic: Annotated[str | None, typer.Option(help="rosbag: the colour image topic.")] = None,
    depth_topic: Annotated[str | None, typer.Option(help="rosbag: the depth topic.")] = None,
    camera_info_topic: Annotated[
        str | None, typer.Option(help="rosbag: the CameraInfo topic (K).")
    ] = None,
    pose_topic: Annotated[
        str | None, typer.Option(help="rosbag: PoseStamped/Odometry of the camera.")
    ] = None,
    every: Annotated[int | None, typer.Option(help="rosbag: every N-th frame.")] = None,
    min_distance: Annotated[
        float | None, typer.Option(help="rosbag: metres between kept frames (with poses).")
    ] = None,
    sfm: Annotated[
        bool | None,
        typer.Option("--sfm", help="Poses and 3-D points from the photos (pycolmap SfM)."),
    ] = None,
    scale_from: Annotated[
        str | None,
        typer.Option(help="--sfm scale: none, poses, depth, or metres between 2 first images."),
    ] = None,
    method: Annotated[
        str | None,
        typer.Option("--method", help="Also build this method's index (e.g. hierarchical)."),
    ] = None,
    overrides: SetOption = None,
    config: ConfigOption = None,
    default_index: Annotated[
        bool,
        typer.Option(
            "--image-index/--no-image-index", help="Build the default method's image index."
        ),
    ] = True,
    replace: Annotated[bool, typer.Option(help="Rebuild a map of the same name.")] = False,
    skip_bad: SkipBadOption = False,
    workers: WorkersOption = 0,
    executor_kind: Annotated[
        str, typer.Option("--executor", help="Where feature extraction runs: local or ray.")
    ] = "local",
    ray_address: Annotated[
        str | None, typer.Option(help="--executor ray: the cluster (default: start one here).")
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Build a map from a dataset folder into the database (one transaction).

    Every build option is also ``--set section.field=value`` (sections image, sift, places,
    registration, sfm, layout, index) and can come from ``--config FILE``.
    """
    plan = maps.plan_build(
        layout,
        method=method,
        flags={
            "places.group": group,
            "places.n_places": places,
            "places.heading_weight": heading_weight,
            "layout.stride": stride,
            "layout.offset": offset,
            "layout.until": until,
            "layout.focal": focal,
            "layout.every_seconds": every_seconds,
            "layout.camera": None if camera is None else str(camera),
            "layout.ignore_poses": ignore_poses,
            "layout.index": index_file,
            "layout.place_column": place_column,
            "sift.n_features": n_features,
            "sift.contrast_threshold": contrast_threshold,
            "sift.min_features": min_features,
            "orb.min_features": min_features,
            "image.max_side": max_side,
            "layout.image_topic": image_topic,
            "layout.depth_topic": depth_topic,
            "layout.camera_info_topic": camera_info_topic,
            "layout.pose_topic": pose_topic,
            "layout.every": every,
            "layout.min_distance": min_distance,
            "sfm.enabled": sfm,
            "sfm.scale_from": scale_from,
        },
        overrides=overrides,
        config=config_of(config),
        default_index=default_index,
    )
    with (
        progress_bar("features", not as_json) as progress,
        progress_bar("method index", not as_json) as index_progress,
    ):
        outcome = maps.build(
            data,
            db,
            plan,
            name=name,
            replace=replace,
            skip_bad=skip_bad,
            executor=executor_kind,
            workers=workers,
            ray_address=ray_address,
            progress=progress,
            index_progress=index_progress,
        )
    emit(outcome, as_json)


@app.command("index")
def index(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: Annotated[str, typer.Option("--method", help="The method whose index to build.")] = (
        "visloc"
    ),
    overrides: SetOption = None,
    config: ConfigOption = None,
    replace: Annotated[bool, typer.Option(help="Rebuild an index the map already has.")] = False,
    retrain: Annotated[
        bool, typer.Option(help="Retrain the vocabulary (implies --replace).")
    ] = False,
    as_json: JsonOption = False,
) -> None:
    """Compute a method's index on a stored map and store it (one transaction)."""
    replace = replace or retrain
    with progress_bar("index", not as_json) as progress:
        outcome = maps.index(
            db,
            map_name,
            method,
            overrides=overrides,
            config=config_of(config),
            replace=replace,
            progress=progress,
        )
    emit(outcome, as_json)


@app.command("add")
def add(
    data: Annotated[Path, typer.Argument(help="Dataset folder (or CSV) of the new images.")],
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    layout: LayoutOption = "folders",
    place: Annotated[
        str | None, typer.Option(help="Put every new image in this place (new or existing).")
    ] = None,
    group: GroupOption = None,
    index_file: CsvIndexOption = None,
    place_column: PlaceColumnOption = None,
    overrides: SetOption = None,
    skip_bad: SkipBadOption = False,
    workers: WorkersOption = 0,
    as_json: JsonOption = False,
) -> None:
    """Add images (and places) to a stored map; its index follows without retraining."""
    plan = maps.plan_build(
        layout,
        flags={
            "places.group": group,
            "layout.index": index_file,
            "layout.place_column": place_column,
        },
        overrides=overrides,
        default_index=False,
    )
    with progress_bar("features", not as_json) as progress:
        outcome = maps.add(
            data,
            db,
            map_name,
            plan,
            place=place,
            skip_bad=skip_bad,
            workers=workers,
            progress=progress,
        )
    emit(outcome, as_json)


@app.command("remove")
def remove(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    image: Annotated[
        list[str] | None, typer.Option("--image", help="An image to remove (its name).")
    ] = None,
    place: Annotated[
        list[str] | None, typer.Option("--place", help="A place to remove, with its images.")
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Remove images or places from a stored map; its index follows."""
    emit(maps.remove(db, map_name, image or [], place or []), as_json)


@app.command("info")
def info(
    db: DbOption = "visloc.db", map_name: MapOption = None, as_json: JsonOption = False
) -> None:
    """Describe the maps in a database."""
    emit(maps.info(db, map_name), as_json)


@app.command("delete")
def delete(
    map_name: Annotated[str, typer.Argument(help="Map to remove.")], db: DbOption = "visloc.db"
) -> None:
    """Remove a map and everything it owns."""
    emit(maps.delete(db, map_name), False)


@app.command("compact")
def compact(db: DbOption = "visloc.db", as_json: JsonOption = False) -> None:
    """Rewrite a SQLite map file in order and give freed space back to the disk (done
    automatically after a replace or delete that frees >= 10 % of the file)."""
    emit(maps.compact(db), as_json)


@app.command("export")
def export(
    colmap: Annotated[
        Path | None, typer.Option(help="Folder for the COLMAP text model (a map with poses).")
    ] = None,
    graph: Annotated[
        Path | None, typer.Option(help="JSON file for the places and their edges.")
    ] = None,
    tum: Annotated[
        Path | None, typer.Option(help="TUM trajectory file for the map's camera poses.")
    ] = None,
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    overrides: SetOption = None,
    as_json: JsonOption = False,
) -> None:
    """Export a map: its poses as a COLMAP model (cameras, images, points3D), its place graph
    as JSON, its camera poses as a TUM trajectory.

    The model's 3-D points are merged across neighbouring views into tracks; ``--set
    tracks.field=value`` changes how (neighbours, max_angle_deg, max_reprojection_px,
    max_depth_ratio, min_track_length: 1 keeps the points one view sees)."""
    with progress_bar("view pairs", not as_json) as progress:
        outcome = maps.export(
            db, map_name, colmap, graph, tum, overrides=overrides, progress=progress
        )
    emit(outcome, as_json)
