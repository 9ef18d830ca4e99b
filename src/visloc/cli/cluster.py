"""visloc cluster: the map shards on a Ray cluster (status, sync after map add, stop)."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.table import Table

from visloc.cli.common import MapOption, console

app = typer.Typer(help="Map shards on a Ray cluster: status, sync, stop.", no_args_is_help=True)

AddressOption = Annotated[
    str, typer.Option("--ray-address", help="The cluster (host:port of its head, or auto).")
]
JsonOption = Annotated[bool, typer.Option("--json", help="JSON instead of a table.")]


def _mib(value: object) -> str:
    return f"{value / 2**20:.0f}" if isinstance(value, int) else "-"


@app.command("status")
def status(
    address: AddressOption = "auto", map_name: MapOption = None, as_json: JsonOption = False
) -> None:
    """Every map shard on the cluster: images, memory, queries served, node."""
    from visloc.methods.placevote.ray_shards import shard_status

    shards = shard_status(address, map_name)
    if as_json:
        console.print_json(json.dumps(shards))
        return
    table = Table("map", "shard", "images", "features MiB", "RSS MiB", "queries", "up s", "node")
    for s in shards:
        where, _, shard = s["name"].rpartition(":")
        table.add_row(
            where.split("@")[0],
            shard,
            str(s.get("images", "-")),
            _mib(s.get("feature_bytes")),
            _mib(s.get("rss_bytes")),
            str(s.get("queries", "-")),
            str(s.get("up_s", "-")),
            str(s.get("node", s.get("error", "-")))[:8],
        )
    console.print(table)
    if not shards:
        console.print("no map shards on this cluster")


@app.command("sync")
def sync(
    address: AddressOption = "auto", map_name: MapOption = None, as_json: JsonOption = False
) -> None:
    """Shards follow their stored map after 'visloc map add' or 'map remove': only the shards
    owning new images read them."""
    from visloc.errors import OptionError
    from visloc.methods.placevote.ray_shards import sync_shards

    if map_name is None:
        raise OptionError("--map names the map whose shards follow it")
    results = sync_shards(address, map_name)
    if as_json:
        console.print_json(json.dumps(results))
        return
    for r in results:
        console.print(
            f"{r['name']}: {r['images']} images ({r['loaded']} read, {r['dropped']} dropped)",
            markup=False,
        )
    if not results:
        console.print(f"no shards of map {map_name!r} on this cluster", markup=False)


@app.command("stop")
def stop(address: AddressOption = "auto", map_name: MapOption = None) -> None:
    """Stop the shards (of one map, or every map) for good."""
    from visloc.methods.placevote.ray_shards import stop_shards

    names = stop_shards(address, map_name)
    console.print(f"stopped {len(names)} shard(s)")
