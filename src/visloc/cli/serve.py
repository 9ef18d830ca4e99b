"""visloc serve: localization over HTTP."""

from __future__ import annotations

from typing import Annotated

import typer

from visloc.cli.common import DbOption, MapOption, SetOption, err_console
from visloc.errors import OptionError
from visloc.methods import DEFAULT_METHOD


def serve(
    db: DbOption = "visloc.db",
    map_name: MapOption = None,
    method: Annotated[str, typer.Option("--method", help="The default method.")] = DEFAULT_METHOD,
    overrides: SetOption = None,
    host: Annotated[str, typer.Option(help="Interface to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
) -> None:
    """Serve localization over HTTP: POST /locate (multipart 'image'), GET /health, GET /."""
    import uvicorn

    from visloc.service.app import LocalizationService, create_app

    if not 0 < port < 65536:
        raise OptionError(f"--port must be in 1-65535, got {port}")
    service = LocalizationService(db, map_name, method, overrides)
    err_console.print(
        f"serving map {service.map_data.info.name!r} ({method}) on http://{host}:{port}",
        markup=False,
    )
    uvicorn.run(create_app(service), host=host, port=port, log_level="warning")
