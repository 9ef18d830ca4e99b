"""The visloc command line: map, locate, methods, eval, serve, cluster, demo (one module per
group).

Exit codes: 0 success; 1 internal error; 2 bad usage or option; 3 unreadable image;
4 missing file, folder or map, or a path that cannot be written; 5 database unreachable or
bad URL; 6 incompatible map; 7 unusable dataset; 8 query with too few features; 9 the service
cannot start; 130 interrupted by Ctrl-C, 143 by SIGTERM (a build's transaction is rolled
back; ``track``, ``eval queries`` and ``eval track`` write the frames done and say where).
"""

from __future__ import annotations

import os
import signal
import sys
from types import FrameType

import typer

from visloc.cli import cluster, demo, eval, locate, map, serve, track
from visloc.cli.common import err_console
from visloc.errors import Interrupted, NotFoundError, VislocError

app = typer.Typer(
    help="visloc: indoor visual localization. Build a map from images, then locate photos in it.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(map.app, name="map")
app.add_typer(eval.app, name="eval")
app.add_typer(cluster.app, name="cluster")
app.command("locate")(locate.locate)
app.command("track")(track.track)
app.command("methods")(locate.list_methods)
app.command("serve")(serve.serve)
app.command("demo")(demo.demo)


def _is_usage_error(exc: Exception) -> bool:
    # Usage errors are click's ClickException; recent Typer vendors its own click, so both are
    # recognised by what they carry (Typer's are TyperExceptions) rather than by importing click.
    usage_kinds: tuple[type, ...] = (typer.TyperException,)
    try:
        import click

        usage_kinds += (click.ClickException,)
    except ImportError:
        pass
    return isinstance(exc, usage_kinds) and hasattr(exc, "show") and hasattr(exc, "exit_code")


#: The exit code of a command stopped by Ctrl-C (128 + SIGINT, as shells report it).
INTERRUPTED = 130


def _interrupted() -> None:
    err_console.print(
        "interrupted: stopped before it finished (a build's unfinished transaction is rolled "
        "back; nothing of it is kept)",
        highlight=False,
        soft_wrap=True,
        markup=False,
    )


def _terminate(signal_number: int, _frame: FrameType | None) -> None:
    """SIGTERM stops a command as Ctrl-C does: what it did is written on the way out."""
    raise Interrupted(signal_number)


def _internal_error(exc: Exception) -> None:
    """A bug: one line naming it (the traceback with ``VISLOC_DEBUG=1``), exit 1."""
    if os.environ.get("VISLOC_DEBUG"):
        raise exc
    err_console.print(
        f"internal error: {type(exc).__name__}: {exc} (set VISLOC_DEBUG=1 for a traceback)",
        highlight=False,
        soft_wrap=True,
        markup=False,
    )
    sys.exit(1)


def main() -> None:
    """Console entry point: user errors become one line on stderr and a documented exit code."""
    signal.signal(signal.SIGTERM, _terminate)
    try:
        code = app(standalone_mode=False)
    except VislocError as exc:
        err_console.print(f"error: {exc}", highlight=False, soft_wrap=True, markup=False)
        sys.exit(exc.exit_code)
    except typer.Exit as exc:
        if exc.exit_code == INTERRUPTED:
            _interrupted()
        sys.exit(exc.exit_code)
    except Interrupted as stop:
        if stop.kept:
            err_console.print(
                f"interrupted: {stop.kept}", highlight=False, soft_wrap=True, markup=False
            )
        else:
            _interrupted()
        sys.exit(stop.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        _interrupted()
        sys.exit(INTERRUPTED)
    except OSError as exc:
        if exc.filename is None:  # not about a path the user named: a bug
            _internal_error(exc)
        # A file or folder named on the command line that cannot be read or written.
        err_console.print(
            f"error: {exc.strerror or exc}: {exc.filename}",
            highlight=False,
            soft_wrap=True,
            markup=False,
        )
        sys.exit(NotFoundError.exit_code)
    except Exception as exc:
        if _is_usage_error(exc):
            # A click usage error (_is_usage_error): click is imported only when one comes.
            exc.show()  # type: ignore[attr-defined]
            sys.exit(exc.exit_code)  # type: ignore[attr-defined]
        _internal_error(exc)
    if code == INTERRUPTED:  # click hands Typer's Exit(130) back as the return value
        _interrupted()
    sys.exit(code if isinstance(code, int) else 0)
