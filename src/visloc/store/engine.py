"""Database engines by path or URL: SQLite files (WAL, foreign keys, a busy timeout) and
PostgreSQL, with URLs fit for errors and logs (the password masked)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import make_url

from visloc.errors import DatabaseError, NotFoundError


def database_url(target: str) -> str:
    """A SQLAlchemy URL from a ``--db`` value: a URL as it is, anything else a SQLite path."""
    if "://" in target:
        return target
    return f"sqlite:///{Path(target).expanduser().resolve()}"


def masked_url(url: str) -> str:
    """A database URL fit for an error or a log: its password, if any, as ``***`` — also in a
    URL SQLAlchemy cannot parse (``user:pw@host:notaport``)."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except (sa_exc.ArgumentError, ValueError):
        pass
    scheme, separator, rest = url.partition("://")
    if not separator:
        return url
    authority_end = len(rest.split("?", 1)[0])
    at = rest.rfind("@", 0, authority_end)
    if at < 0 or ":" not in rest[:at]:
        return url
    user = rest[:at].split(":", 1)[0]
    return f"{scheme}://{user}:***{rest[at:]}"


def has_password(target: str) -> bool:
    """Whether a ``--db`` value carries a password."""
    if "://" not in target:
        return False
    try:
        return make_url(target).password is not None
    except (sa_exc.ArgumentError, ValueError):
        return masked_url(target) != target


def driver_reason(exc: sa_exc.DBAPIError) -> str:
    """The driver's first line about a failure."""
    return str(exc.orig).strip().splitlines()[0] if exc.orig else str(exc)


def sqlite_bytes(conn: Connection) -> int:
    """The size of a SQLite database (its pages, the write-ahead log's included)."""
    pages = conn.exec_driver_sql("PRAGMA page_count").scalar_one()
    return int(pages) * int(conn.exec_driver_sql("PRAGMA page_size").scalar_one())


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.close()


def connect(target: str, *, create: bool = False) -> tuple[Engine, str, str]:
    """An engine for a SQLite path or SQLAlchemy URL, the URL as errors show it (masked), and
    the URL itself (a SQLite path made absolute). Without ``create`` a SQLite file that does
    not exist is a :class:`NotFoundError`; unparseable URLs and unknown drivers are
    :class:`DatabaseError`."""
    url = database_url(target)
    shown = masked_url(url)
    try:
        parsed = make_url(url)
    except (sa_exc.ArgumentError, ValueError) as exc:
        raise DatabaseError(f"not a database URL: {shown}") from exc
    # A SQLite URI ("file:...?mode=ro&uri=true") names its file in SQLite's own syntax.
    if parsed.get_backend_name() == "sqlite" and not parsed.query.get("uri"):
        path = Path(parsed.database or "")
        if not create and not path.is_file():
            raise NotFoundError(f"no map database at {path} (build one with 'visloc map build')")
        if create:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise DatabaseError(
                    f"cannot create a database at {path}: {exc.strerror or exc}"
                ) from exc
    connect_args: dict[str, Any] = {}
    if parsed.get_backend_name() == "postgresql":
        connect_args["connect_timeout"] = 5
    try:
        engine = create_engine(parsed, connect_args=connect_args, pool_pre_ping=True)
    except (sa_exc.ArgumentError, sa_exc.NoSuchModuleError, ImportError) as exc:
        raise DatabaseError(f"unsupported database URL {shown}: {exc}") from exc
    if parsed.get_backend_name() == "sqlite":
        event.listen(engine, "connect", _sqlite_pragmas)
    return engine, shown, url
