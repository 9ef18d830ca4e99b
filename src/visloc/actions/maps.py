"""Map actions: build, index, describe and delete maps; the build's option tree.

A build's options come from three trees, all set with ``--set section.field=value`` or from a
``--config`` file: the build's own (:class:`BuildOptions`: ``image``, ``sift``, ``places``,
``registration``), the layout's (``layout.<field>``) and the index options of the method being
built (``index.<field>``, or the field alone, as before).
"""

from __future__ import annotations

import dataclasses
import json
from contextlib import closing
from pathlib import Path
from typing import Any

from visloc.config import apply_overrides, config_assignments, option_names
from visloc.engine import create_executor
from visloc.errors import OptionError
from visloc.io.layouts import get_reader
from visloc.mapping.build import BuildOptions, BuildSummary, IndexRequest, build_map
from visloc.mapping.index import index_map
from visloc.methods import DEFAULT_METHOD, get_method
from visloc.methods.indexing import ProgressCallback
from visloc.results import Outcome, Table
from visloc.store import MapData, MapStore

BUILD_SECTIONS = tuple(f.name for f in dataclasses.fields(BuildOptions))


@dataclasses.dataclass(frozen=True)
class BuildPlan:
    """Everything a build was asked to do, checked before any image is read."""

    layout: str
    layout_options: Any
    options: BuildOptions
    indexes: list[IndexRequest]


def index_request(method: str, assignments: list[str]) -> IndexRequest:
    """The indexer of a method with its index options set (a method without one is refused)."""
    spec = get_method(method)
    if spec.indexer is None:
        if assignments:
            raise OptionError(
                f"method {method!r} has no index, so no index options: {', '.join(assignments[:3])}"
            )
        raise OptionError(f"method {method!r} needs no index: it localizes from the features")
    try:
        options = apply_overrides(spec.indexer.options, assignments)
    except OptionError as exc:
        raise OptionError(f"index of {method}: {exc}") from None
    return IndexRequest(spec.indexer, options, method)


def plan_build(
    layout: str,
    *,
    method: str | None = None,
    flags: dict[str, Any] | None = None,
    overrides: list[str] | None = None,
    config: dict[str, Any] | None = None,
    default_index: bool = True,
) -> BuildPlan:
    """The build's options from CLI flags (``section.field`` -> value, applied first), a
    config mapping and ``--set`` assignments, each routed to the tree it names.

    Every map gets the default method's index unless ``default_index`` is off; ``method``
    adds its own index (its options: ``index.<field>``, or the field alone)."""
    reader = get_reader(layout)
    assignments = [
        f"{key}={json.dumps(value)}" for key, value in (flags or {}).items() if value is not None
    ]
    assignments += config_assignments(config or {}) + list(overrides or [])
    build, layout_part, index_part = [], [], []
    for assignment in assignments:
        key = assignment.partition("=")[0].strip()
        head, _, _rest = key.partition(".")
        if head in BUILD_SECTIONS:
            build.append(assignment)
        elif head == "layout":
            layout_part.append(assignment.removeprefix("layout."))
        elif head == "index":
            index_part.append(assignment.removeprefix("index."))
        elif method is not None and get_method(method).indexer is not None:
            index_part.append(assignment)
        else:
            valid = [
                *option_names(BuildOptions()),
                *(f"layout.{n}" for n in option_names(reader.options)),
            ]
            raise OptionError(
                f"unknown build option {key[:80]!r}; the build takes {', '.join(valid)} "
                "(index options need a --method that has an index)"
            )
    try:
        options = apply_overrides(BuildOptions(), build)
        layout_options = apply_overrides(reader.options, layout_part)
    except OptionError as exc:
        raise OptionError(f"map build: {exc}") from None
    indexes = []
    if method is not None and (get_method(method).indexer is not None or index_part):
        indexes = [index_request(method, index_part)]
    elif method is None and index_part:
        indexes = [index_request(DEFAULT_METHOD, index_part)]
    built = {r.indexer.key for r in indexes}
    default = get_method(DEFAULT_METHOD).indexer
    if default_index and default is not None and default.key not in built:
        indexes.insert(0, IndexRequest(default, default.options, DEFAULT_METHOD))
    return BuildPlan(reader.name, layout_options, options, indexes)


def build_summary(
    data: Path,
    db: str,
    plan: BuildPlan,
    *,
    name: str | None = None,
    replace: bool = False,
    skip_bad: bool = False,
    executor: str = "local",
    workers: int = 0,
    ray_address: str | None = None,
    progress: ProgressCallback | None = None,
    index_progress: ProgressCallback | None = None,
) -> BuildSummary:
    """Read the dataset and build the map into the database (the CLI's and the Python API's
    build)."""
    dataset = get_reader(plan.layout).read(data, plan.layout_options)
    map_name = name or (Path(data).stem if Path(data).is_file() else Path(data).resolve().name)
    with (
        closing(create_executor(executor, workers, ray_address)) as pool,
        MapStore.open(db, create=True) as store,
    ):
        return build_map(
            dataset,
            store,
            pool,
            name=map_name,
            options=plan.options,
            replace=replace,
            skip_bad_images=skip_bad,
            progress=progress,
            indexes=plan.indexes,
            index_progress=index_progress,
        )


def build(data: Path, db: str, plan: BuildPlan, **how: Any) -> Outcome:
    """:func:`build_summary`, and what was built in words (``how``: its keywords)."""
    summary = build_summary(data, db, plan, **how)
    return Outcome(summary.to_dict(), lines=summary_lines(summary))


def summary_lines(summary: BuildSummary) -> list[str]:
    """A build summary in words."""
    lines = [
        f"map {summary.map_name}: {summary.places} places, {summary.edges} edges, "
        f"{summary.images} images, {summary.features} features, {len(summary.skipped)} "
        f"skipped, {summary.seconds:.1f} s"
    ]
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
        lines.append(line)
    lines += [f"  skipped {item['image']}: {item['reason']}" for item in summary.skipped]
    lines += [f"  note: {note}" for note in summary.notes]
    if summary.empty_places:
        lines.append(f"  places left without images: {', '.join(summary.empty_places)}")
    return lines


def index(
    db: str,
    map_name: str | None,
    method: str,
    *,
    overrides: list[str] | None = None,
    config: dict[str, Any] | None = None,
    replace: bool = False,
    progress: ProgressCallback | None = None,
) -> Outcome:
    """Compute a method's index on a stored map and store it (one transaction)."""
    table = (config or {}).get("index", config or {})
    request = index_request(method, [*config_assignments(table), *(overrides or [])])
    with MapStore.open(db) as store:
        done = index_map(store, map_name, request, replace=replace, progress=progress)
    lines = [
        f"map {done['map']}: {done['index']} index for {method} over "
        f"{done['images']} images, {done['bytes'] / 2**20:.1f} MiB, {done['seconds']:.1f} s"
    ]
    if "edges_by" in done:
        lines.append("neighbouring places found: " + edges_found(done["edges_by"]))
    return Outcome(done, lines=lines)


def edges_found(edges_by: dict[str, int]) -> str:
    """How a map's edges were found, in words ("3 by visual overlap, 2 by capture order")."""
    words = {"layout": "from the layout", "overlap": "by visual overlap",
             "capture_order": "by the order of capture"}  # fmt: skip
    found = [f"{edges_by[k]} {w}" for k, w in words.items() if edges_by.get(k)]
    return ", ".join(found) or "none"


def add(
    data: Path,
    db: str,
    map_name: str | None,
    plan: BuildPlan,
    *,
    place: str | None = None,
    skip_bad: bool = False,
    workers: int = 0,
    progress: ProgressCallback | None = None,
) -> Outcome:
    """Add a dataset's images to a stored map (its own feature settings), updating its index."""
    from visloc.mapping.update import add_images

    dataset = get_reader(plan.layout).read(data, plan.layout_options)
    with closing(create_executor("local", workers)) as pool, MapStore.open(db) as store:
        done = add_images(
            store,
            map_name,
            dataset,
            pool,
            place=place,
            places=plan.options.places,
            skip_bad_images=skip_bad,
            progress=progress,
        )
    return Outcome(done, lines=_update_lines(done, f"added {done['added_images']} images"))


def remove(db: str, map_name: str | None, images: list[str], places: list[str]) -> Outcome:
    """Remove images or places from a stored map, updating its index."""
    from visloc.mapping.update import remove_images

    if not images and not places:
        raise OptionError("say what to remove: --image NAME or --place NAME")
    with MapStore.open(db) as store:
        done = remove_images(store, map_name, images=images, places=places)
    return Outcome(done, lines=_update_lines(done, f"removed {done['removed_images']} images"))


def _update_lines(done: dict[str, Any], what: str) -> list[str]:
    lines = [f"map {done['map']}: {what}"]
    if done.get("added_places"):
        lines.append("  new places: " + ", ".join(done["added_places"]))
    if done["indexes_updated"]:
        lines.append("  indexes updated: " + ", ".join(done["indexes_updated"]))
    if done["indexes_dropped"]:
        lines.append(
            "  indexes dropped (they cannot follow changes; rebuild with 'visloc map index'): "
            + ", ".join(done["indexes_dropped"])
        )
    return lines


def info(db: str, map_name: str | None) -> Outcome:
    """The maps in a database."""
    with MapStore.open(db) as store:
        infos = [store.map_info(map_name)] if map_name else store.list_maps()
        tables = [
            Table(
                ["map", "layout", "places", "edges", "edges from", "images", "features", "created"],
                [
                    [
                        i.name,
                        i.layout,
                        i.n_places,
                        i.n_edges,
                        edges_found(i.summary.get("edges_by") or {"layout": i.n_edges}),
                        i.n_images,
                        i.n_features,
                        i.created_at,
                    ]
                    for i in infos
                ],
            )
        ]
        if map_name:
            tables.append(
                neighbours_table(store.load_map(map_name, features="none", artefacts=False))
            )
    return Outcome([vars(i) for i in infos], tables=tables)


#: At most this many of a map's edges are listed by ``map info --map``.
MAX_LISTED_EDGES = 200


def neighbours_table(map_data: MapData) -> Table:
    """A map's neighbouring places, by weight (at most :data:`MAX_LISTED_EDGES` rows)."""
    name = {p.id: p.name for p in map_data.places}
    edges = sorted(map_data.edges, key=lambda e: (-e[2], name[e[0]], name[e[1]]))
    rows = [[name[a], name[b], weight] for a, b, weight in edges[:MAX_LISTED_EDGES]]
    return Table(["place", "neighbour", "weight"], rows)


def delete(db: str, map_name: str) -> Outcome:
    """Remove a map and everything it owns."""
    with MapStore.open(db) as store:
        store.delete_map(map_name)
    return Outcome({"deleted": map_name}, lines=[f"deleted map {map_name}"])


def compact(db: str) -> Outcome:
    """Rewrite a SQLite map file in order (the store also does it after large deletions)."""
    with MapStore.open(db) as store:
        sizes = store.compact()
    if sizes is None:
        return Outcome(
            {"compacted": False},
            lines=["a database server reclaims and orders its own storage: nothing to do"],
        )
    before, after = sizes
    return Outcome(
        {"compacted": True, "bytes_before": before, "bytes_after": after},
        lines=[f"compacted {db}: {before / 2**20:,.1f} MiB -> {after / 2**20:,.1f} MiB"],
    )


def export(
    db: str,
    map_name: str | None,
    colmap: Path | None,
    graph: Path | None,
    tum: Path | None = None,
    *,
    overrides: list[str] | None = None,
    progress: ProgressCallback | None = None,
) -> Outcome:
    """Write a map's poses, cameras and 3-D points as a COLMAP text model (``colmap``; its
    tracks as ``overrides`` set :class:`~visloc.mapping.tracks.TrackOptions`), its places and
    edges as JSON (``graph``), its camera poses as a TUM trajectory (``tum``)."""
    from visloc.mapping.export import export_model, place_graph
    from visloc.mapping.tracks import TrackOptions

    if colmap is None and graph is None and tum is None:
        raise OptionError("say what to export: --colmap FOLDER, --graph FILE.json, --tum FILE")
    assignments = [a.removeprefix("tracks.") for a in overrides or []]
    options = apply_overrides(TrackOptions(), assignments)
    with MapStore.open(db) as store:
        map_data = store.load_map(map_name, features="lazy" if colmap else "none")
        written = (
            export_model(map_data, colmap, options, progress=progress) if colmap is not None else {}
        )
    done: dict[str, Any] = {"map": map_data.info.name}
    lines = []
    if colmap is not None:
        done |= {"folder": str(colmap), **written}
        lines.append(
            f"map {done['map']}: {written['images']} images, {written['cameras']} cameras, "
            f"{written['points3D']} 3-D points as a COLMAP model in {colmap}"
            + (
                f" (mean track length {written['mean_track_length']:.2f} views)"
                if written["points3D"]
                else ""
            )
        )
    if tum is not None:
        from visloc.eval.poses_out import write_map_tum

        tum.parent.mkdir(parents=True, exist_ok=True)
        written_poses, source = write_map_tum(map_data.images, tum)
        done |= {"tum": str(tum), "poses": written_poses, "timestamps": source}
        lines.append(
            f"map {done['map']}: {written_poses} camera poses in {tum} (timed by {source})"
        )
    if graph is not None:
        places = place_graph(map_data)
        graph.parent.mkdir(parents=True, exist_ok=True)
        graph.write_text(json.dumps(places, indent=1) + "\n")
        counted = {"places": len(places["places"]), "edges": len(places["edges"])}
        done |= {"graph": str(graph), **counted}
        lines.append(
            f"map {done['map']}: {done['places']} places and {done['edges']} edges in {graph}"
        )
    return Outcome(done, lines=lines)
