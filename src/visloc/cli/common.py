"""What every command shares: option types, progress bars and rendering of outcomes."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table as RichTable

from visloc.config import DB_ENVIRONMENT, read_config_file
from visloc.results import Outcome


def _console(stderr: bool = False) -> Console:
    """A console as wide as the terminal, or, writing to a pipe or a file, as wide as its
    lines and tables are (rich would cut them at 80 columns); ``COLUMNS`` decides if set."""
    stream = sys.stderr if stderr else sys.stdout
    terminal = stream.isatty() or bool(os.environ.get("COLUMNS"))
    return Console(stderr=stderr, width=None if terminal else UNBOUNDED_COLUMNS)


#: The width of output that goes to a pipe or a file: no line or table is cut.
UNBOUNDED_COLUMNS = 100_000

console = _console()
err_console = _console(stderr=True)

DbOption = Annotated[
    str,
    typer.Option(
        "--db", envvar=DB_ENVIRONMENT, help="SQLite file path or SQLAlchemy URL ($VISLOC_DB)."
    ),
]
MapOption = Annotated[str | None, typer.Option("--map", help="Map name (default: the only one).")]
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override an option: section.field=value (JSON value)."),
]
ConfigOption = Annotated[
    Path | None, typer.Option("--config", help="Options from a TOML or YAML file.")
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
WorkersOption = Annotated[int, typer.Option("--workers", help="Worker threads (0 = per CPU).")]
ReportOption = Annotated[Path, typer.Option("--report", help="Folder for PNGs and report.html.")]
# Dataset options shared by the commands that read a dataset (map build, map add, eval).
GroupOption = Annotated[
    int | None, typer.Option(help="Consecutive images per place (places.group).")
]
CsvIndexOption = Annotated[
    str | None, typer.Option("--index", help="csv: the CSV file (layout.index).")
]
PlaceColumnOption = Annotated[
    str | None, typer.Option(help="csv: the column that names the place.")
]
SkipBadOption = Annotated[bool, typer.Option(help="List unreadable images instead of failing.")]


def warn_if_password_in_argv(db: str) -> None:
    """Say so when a database password was typed on the command line (where ``ps`` shows
    it to every local user for as long as the process runs)."""
    from visloc.store import has_password

    if db in sys.argv and has_password(db):
        err_console.print(
            f"warning: the database password is visible to other users in ps; "
            f"put the URL in ${DB_ENVIRONMENT} instead of --db",
            highlight=False,
            soft_wrap=True,
            markup=False,
        )


def data_root() -> Path:
    """Where the shared data lives: $VISLOC_DATA, default ../shared/data."""
    return Path(os.environ.get("VISLOC_DATA", "../shared/data"))


def config_of(path: Path | None) -> dict[str, Any]:
    """The options in a ``--config`` file ({} without one)."""
    return {} if path is None else read_config_file(path)


@contextmanager
def progress_bar(description: str, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar on stderr, as a (done, total) callback.

    The bar appears on the first update, so work that fails before it starts prints only its
    error line.
    """
    state: dict[str, Any] = {}

    def update(done: int, total: int) -> None:
        if not enabled:
            return
        if "progress" not in state:
            progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=err_console,
            )
            # The task starts with the first update's numbers: a task made with rich's
            # default total showed "0/100" before the real count.
            task = progress.add_task(escape(description), total=total, completed=done)
            progress.start()
            state["progress"], state["task"] = progress, task
        state["progress"].update(state["task"], completed=done, total=total)

    try:
        yield update
    finally:
        if "progress" in state:
            state["progress"].stop()


def bars(enabled: bool) -> Callable[[str], Any]:
    """A progress-bar factory (label -> bar) that is silent when ``enabled`` is false."""
    return lambda label: progress_bar(label, enabled)


def cell(value: Any) -> str:
    """One table cell: floats to 3 decimals, None empty."""
    if isinstance(value, float):
        return f"{value:.3f}"
    return "" if value is None else str(value)


def emit(outcome: Outcome, as_json: bool) -> None:
    """Print an outcome: its data as JSON, or its lines and tables for a person."""
    if as_json:
        sys.stdout.write(json.dumps(outcome.data, indent=2, default=str) + "\n")
        return
    for line in outcome.lines:
        console.print(line, highlight=False, markup=False)
    for table in outcome.tables:
        rendered = RichTable(*table.columns, title=table.title)
        for row in table.rows:
            rendered.add_row(*(escape(cell(v)) for v in row))
        console.print(rendered)
    for line in outcome.notes:
        console.print(line, highlight=False, markup=False)
    if outcome.report:
        err_console.print(f"report: {outcome.report}", highlight=False, markup=False)
