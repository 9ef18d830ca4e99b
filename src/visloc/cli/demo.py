"""visloc demo: the main job on the embedded default (SQLite file, local executor)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from visloc.cli.common import DbOption, ReportOption, console, data_root, progress_bar


def demo(
    data: Annotated[
        Path | None, typer.Option(help="Data folder (default $VISLOC_DATA or ../shared/data).")
    ] = None,
    db: DbOption = "out/demo.db",
    report: ReportOption = Path("out/demo"),
) -> None:
    """Build maps from the shared data, locate held-out images, write the HTML report."""
    from visloc.demo import run_demo

    run_demo(data or data_root(), db, report, console, progress_bar)
