"""Errors a user can cause, each with the CLI exit code that reports it.

Every error raised on purpose by visloc derives from :class:`VislocError`; the CLI prints its
message on one line and exits with its ``exit_code``, and the HTTP service maps it to a 4xx.
"""

from __future__ import annotations

import signal
from typing import Any


class Interrupted(BaseException):
    """Work stopped by Ctrl-C (SIGINT) or SIGTERM. On its way out, a loop that keeps what it
    did hands it on (``partial``) to the caller that writes it, which says what was kept
    (``kept``); the CLI prints that line and exits 128 + the signal's number. Not a
    KeyboardInterrupt: the command line's framework would turn that into a bare abort."""

    def __init__(self, signal_number: int = signal.SIGINT, kept: str = "", partial: Any = None):
        super().__init__(kept)
        self.signal_number = signal_number
        self.kept = kept
        self.partial = partial

    @classmethod
    def of(cls, stop: BaseException, *, kept: str = "", partial: Any = None) -> Interrupted:
        """The interruption ``stop`` (a plain Ctrl-C or one of these) with what was done."""
        number = stop.signal_number if isinstance(stop, Interrupted) else signal.SIGINT
        return cls(number, kept or (stop.kept if isinstance(stop, Interrupted) else ""), partial)

    @property
    def exit_code(self) -> int:
        """128 + the signal's number, as shells report it (130: SIGINT, 143: SIGTERM)."""
        return 128 + self.signal_number


#: What stops a long loop that keeps its work: Ctrl-C as Python raises it, or SIGTERM.
STOPS = (KeyboardInterrupt, Interrupted)


class VislocError(Exception):
    """Base class: a problem with the user's input or environment, not a bug."""

    exit_code = 1
    http_status = 400


class ImageError(VislocError):
    """An image could not be decoded: corrupt, truncated, empty, unknown format or too large."""

    exit_code = 3
    http_status = 422


class NotFoundError(VislocError):
    """A file, folder or map that was named does not exist."""

    exit_code = 4
    http_status = 404


class DatabaseError(VislocError):
    """The database URL is malformed or the server does not answer."""

    exit_code = 5
    http_status = 424


class DatabaseUnavailableError(DatabaseError):
    """The database stopped answering mid-work (its server stopped, restarting, out of reach):
    the same request may succeed shortly. The service answers it 503 with ``Retry-After`` and
    :attr:`public_detail` (the message, which names the server, goes to its log)."""

    http_status = 503
    public_detail = "the map database is not answering: try again shortly"


class IncompatibleMapError(VislocError):
    """The map was built by another schema version or with settings the request cannot use."""

    exit_code = 6
    http_status = 409


class DatasetError(VislocError):
    """A dataset folder has nothing usable in it (no images, an empty place, no poses...)."""

    exit_code = 7
    http_status = 422


class InsufficientFeaturesError(VislocError):
    """A query image has too few features to localize (the camera should turn and retry)."""

    exit_code = 8
    http_status = 422


class OptionError(VislocError):
    """An option value is out of range or names something unknown."""

    exit_code = 2
    http_status = 422


class FrameOrderError(OptionError):
    """A stream's frame stamped before the one it follows: a conflict with the stream's state
    (HTTP 409), not a bad value."""

    http_status = 409


class ServiceError(VislocError):
    """The service cannot start: its port is taken, or its workers cannot serve the map."""

    exit_code = 9
    http_status = 503
