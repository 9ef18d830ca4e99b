"""visloc serve: localization over HTTP."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visloc.cli.common import DbOption, MapOption, SetOption, err_console, warn_if_password_in_argv
from visloc.engine.executor import check_executor
from visloc.errors import OptionError
from visloc.methods import DEFAULT_METHOD
from visloc.methods.registry import get_method, settable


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
    body_timeout: Annotated[
        float, typer.Option(help="Seconds a client may take to send a whole request body.")
    ] = 30.0,
    min_body_rate: Annotated[
        int, typer.Option(help="Bytes a second a request body must average (after 5 s).")
    ] = 1024,
    max_connections: Annotated[int, typer.Option(help="Open connections at once, in all.")] = 512,
    max_connections_per_ip: Annotated[
        int, typer.Option(help="Open connections at once from one client address.")
    ] = 64,
    worker_memory_mb: Annotated[
        int, typer.Option(help="Address-space limit of each worker in MiB (0: none).")
    ] = 0,
    cache_mb: Annotated[
        int,
        typer.Option(help="Each worker's cache of map features in MiB (0: read as needed)."),
    ] = 256,
    api_keys: Annotated[
        Path | None,
        typer.Option(help="File of API keys, one per line: every route but /health needs one."),
    ] = None,
    rate_limit: Annotated[
        float, typer.Option(help="Requests a second per key or client (0: unlimited).")
    ] = 0.0,
    burst: Annotated[int, typer.Option(help="Requests a key or client may send at once.")] = 20,
    auth_rate_limit: Annotated[
        float,
        typer.Option(help="With keys: requests a second per address that may lack a valid key."),
    ] = 1.0,
    public_url: Annotated[
        str | None,
        typer.Option(help="The URL browsers use (its origin is the page's; default: the bind)."),
    ] = None,
    allowed_hosts: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated Host names answered (default: the bind address, localhost; "
            "'*': any)."
        ),
    ] = None,
    cors_origin: Annotated[
        str | None, typer.Option(help="One other origin allowed to call the API (CORS).")
    ] = None,
    docs: Annotated[bool, typer.Option(help="Serve /docs and /openapi.json.")] = True,
    tls_cert: Annotated[
        Path | None, typer.Option(help="Certificate chain (PEM): serve HTTPS (with --tls-key).")
    ] = None,
    tls_key: Annotated[Path | None, typer.Option(help="The certificate's key (PEM).")] = None,
    max_sessions: Annotated[int, typer.Option(help="Tracking sessions open at once, in all.")] = 64,
    sessions_per_key: Annotated[
        int, typer.Option(help="Tracking sessions open at once per key or client.")
    ] = 8,
    session_ttl: Annotated[
        float, typer.Option(help="Seconds a tracking session may stay idle before it is freed.")
    ] = 300.0,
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
    """Serve localization over HTTP: POST /locate (multipart 'image'), tracking sessions
    (POST /sessions, POST /sessions/{id}/frames, DELETE /sessions/{id}), GET / (a page),
    /health, /metrics, /docs."""
    from visloc.service.app import LocalizationService, ServiceOptions
    from visloc.service.security import ApiKeys
    from visloc.service.server import bind, run

    if not 0 <= shards <= 1024:
        raise OptionError(f"--shards must be in 0-1024, got {shards}")
    # In the user's unit, before it becomes bytes (int() of NaN would be a traceback).
    if not 0.01 <= max_upload_mb <= 1024:
        raise OptionError(f"--max-upload-mb must be 0.01-1024, got {max_upload_mb}")
    if check_executor(executor) == "ray":
        check_cluster_method(method, shards)
    options = ServiceOptions(
        workers=workers,
        max_waiting=queue,
        deadline_s=deadline,
        max_upload_bytes=int(max_upload_mb * 2**20),
        header_timeout_s=read_timeout,
        stall_timeout_s=read_timeout,
        body_timeout_s=body_timeout,
        min_body_rate=min_body_rate,
        max_connections=max_connections,
        max_connections_per_ip=max_connections_per_ip,
        worker_memory_mb=worker_memory_mb,
        cache_mb=cache_mb,
        rate_limit=rate_limit,
        burst=burst,
        auth_rate_limit=auth_rate_limit,
        bind_host=host,
        port=port,
        public_url=public_url,
        cors_origin=cors_origin,
        allowed_hosts=tuple(allowed_hosts.split(",")) if allowed_hosts is not None else None,
        docs=docs,
        api_keys=ApiKeys.from_file(api_keys) if api_keys is not None else None,
        shards_on_cluster=executor == "ray" and "shards.count" in settable(method),
        max_sessions=max_sessions,
        sessions_per_key=sessions_per_key,
        session_ttl_s=session_ttl,
        tls_cert=None if tls_cert is None else str(tls_cert),
        tls_key=None if tls_key is None else str(tls_key),
    )
    warn_if_password_in_argv(db)
    sock = bind(host, port)  # a port in use is an error before anything is announced
    # Last, once every option is known good: it may start a cluster.
    if executor == "ray":
        overrides = [*(overrides or []), *cluster_overrides(method, ray_address, shards)]
    service = LocalizationService(db, map_name, method, overrides, options)
    err_console.print(
        f"serving map {service.map_data.info.name!r} ({method}, {options.pool_size} workers) "
        f"on {options.scheme}://{host}:{port}",
        markup=False,
    )
    run(service, sock)


def check_cluster_method(method: str, shards: int) -> None:
    """Refuse a method that cannot run on a cluster (or be sharded), before anything starts."""
    if not get_method(method).runs_on_cluster:
        raise OptionError(f"--executor ray: method {method!r} does not run on a cluster")
    if shards and "shards.count" not in settable(method):
        raise OptionError(f"--shards: method {method!r} does not search a map in shards")


def cluster_overrides(method: str, address: str | None, shards: int) -> list[str]:
    """The method's ``executor`` section set to a Ray cluster (and the default's ``shards``;
    the method was checked by :func:`check_cluster_method`); with no address a cluster is
    started in this process (it ends with it), and the workers join it."""
    if not address:
        from visloc.engine.ray_executor import connect
        from visloc.methods.placevote.ray_shards import cluster_address

        connect("")
        address = cluster_address()
    assignments = ["executor.kind=ray", f"executor.ray_address={address}"]
    return assignments + ([f"shards.count={shards}"] if shards else [])
