"""visloc serve: localization over HTTP."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visloc.cli.common import DbOption, MapOption, SetOption, err_console
from visloc.engine.executor import check_executor
from visloc.errors import OptionError
from visloc.methods import DEFAULT_METHOD


def serve(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: Annotated[str, typer.Option("--method", help="The default method.")] = DEFAULT_METHOD,
    overrides: SetOption = None,
    host: Annotated[str, typer.Option(help="Interface to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    workers: Annotated[
        int, typer.Option(help="Worker processes answering queries (0: one per core).")
    ] = 0,
    queue: Annotated[
        int, typer.Option(help="Queries that may wait for a worker (0: 4 per worker).")
    ] = 0,
    deadline: Annotated[
        float, typer.Option(help="Seconds a query may run before a 504 (its worker restarts).")
    ] = 30.0,
    max_upload_mb: Annotated[float, typer.Option(help="Largest upload accepted (MiB).")] = 16.0,
    read_timeout: Annotated[
        float, typer.Option(help="Seconds a client may take to send headers, or stall a body.")
    ] = 10.0,
    worker_memory_mb: Annotated[
        int, typer.Option(help="Address-space limit of each worker in MiB (0: none).")
    ] = 0,
    api_keys: Annotated[
        Path | None,
        typer.Option(help="File of API keys, one per line: every route but /health needs one."),
    ] = None,
    rate_limit: Annotated[
        float, typer.Option(help="Requests a second per key or client (0: unlimited).")
    ] = 0.0,
    burst: Annotated[int, typer.Option(help="Requests a key or client may send at once.")] = 20,
    cors_origin: Annotated[
        str | None, typer.Option(help="One other origin allowed to call the API (CORS).")
    ] = None,
    docs: Annotated[bool, typer.Option(help="Serve /docs and /openapi.json.")] = True,
    executor: Annotated[
        str,
        typer.Option(
            help="Where the map is searched: local (each worker) or ray (shards on a cluster)."
        ),
    ] = "local",
    ray_address: Annotated[
        str | None,
        typer.Option(help="--executor ray: the cluster (default: start one on this machine)."),
    ] = None,
    shards: Annotated[
        int, typer.Option(help="--executor ray: shards of the map (0: one per cluster CPU).")
    ] = 0,
) -> None:
    """Serve localization over HTTP: POST /locate (multipart 'image'), GET / (a page),
    /health, /metrics, /docs."""
    from visloc.service.app import LocalizationService, ServiceOptions
    from visloc.service.security import ApiKeys
    from visloc.service.server import run

    checks = [
        (0 < port < 65536, f"--port must be in 1-65535, got {port}"),
        (0 <= workers <= 256, f"--workers must be in 0-256, got {workers}"),
        (0 <= queue <= 100_000, f"--queue must be in 0-100000, got {queue}"),
        (0.1 <= deadline <= 3600, f"--deadline must be 0.1-3600 s, got {deadline}"),
        (0.01 <= max_upload_mb <= 1024, f"--max-upload-mb must be 0.01-1024, got {max_upload_mb}"),
        (0 <= worker_memory_mb <= 1_000_000, "--worker-memory-mb must be 0-1000000"),
        (0 <= rate_limit <= 100_000, f"--rate-limit must be 0-100000, got {rate_limit}"),
        (1 <= burst <= 100_000, f"--burst must be 1-100000, got {burst}"),
        (0.1 <= read_timeout <= 600, f"--read-timeout must be 0.1-600 s, got {read_timeout}"),
        (0 <= shards <= 1024, f"--shards must be in 0-1024, got {shards}"),
    ]
    for ok, message in checks:
        if not ok:
            raise OptionError(message)
    check_executor(executor)
    if cors_origin is not None and not cors_origin.startswith(("http://", "https://")):
        raise OptionError(
            f"--cors-origin must be an origin like https://app.example, not {cors_origin[:80]}"
        )
    # Last, once every option is known good: it may start a cluster.
    if executor == "ray":
        overrides = [*(overrides or []), *cluster_overrides(method, ray_address, shards)]
    options = ServiceOptions(
        workers=workers,
        max_waiting=queue,
        deadline_s=deadline,
        max_upload_bytes=int(max_upload_mb * 2**20),
        header_timeout_s=read_timeout,
        body_timeout_s=read_timeout,
        worker_memory_mb=worker_memory_mb,
        rate_limit=rate_limit,
        burst=burst,
        cors_origin=cors_origin,
        docs=docs,
        api_keys=ApiKeys.from_file(api_keys) if api_keys is not None else None,
        shards_on_cluster=executor == "ray",
    )
    service = LocalizationService(db, map_name, method, overrides, options)
    err_console.print(
        f"serving map {service.map_data.info.name!r} ({method}, {options.pool_size} workers) "
        f"on http://{host}:{port}",
        markup=False,
    )
    run(service, host, port)


def cluster_overrides(method: str, address: str | None, shards: int) -> list[str]:
    """The default method's options that search the map in shards on a Ray cluster; with no
    address a cluster is started in this process (it ends with it), and the workers join it."""
    if method != "visloc":
        raise OptionError(f"--executor ray serves the visloc method, not {method}")
    if not address:
        from visloc.engine.ray_shards import cluster_address, connect

        connect("")
        address = cluster_address()
    assignments = ["shards.executor=ray", f"shards.ray_address={address}"]
    return assignments + ([f"shards.count={shards}"] if shards else [])
