"""Shared fixtures: the real data folder, and a database on SQLite and on PostgreSQL."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy.engine import make_url

REPO = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    """$VISLOC_DATA, default ../shared/data relative to the repository root."""
    return Path(os.environ.get("VISLOC_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real image data; tests that need it skip, with the reason, where it is absent."""
    root = data_root()
    if not (root / "7scenes-redkitchen").is_dir() or not (root / "corridor").is_dir():
        pytest.skip(f"real data not found at {root}: set VISLOC_DATA to the shared data folder")
    return root


def postgres_admin_url() -> str | None:
    """The PostgreSQL server the tests may create databases on (started by .ci/run)."""
    return os.environ.get("VISLOC_TEST_POSTGRES_URL") or None


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """A fresh, empty PostgreSQL database for one test, dropped afterwards."""
    import psycopg

    base = postgres_admin_url()
    if base is None:
        if os.environ.get("CI"):
            pytest.fail("CI must provide VISLOC_TEST_POSTGRES_URL (see scripts/postgres.sh)")
        pytest.skip("no PostgreSQL server: set VISLOC_TEST_POSTGRES_URL (scripts/postgres.sh)")
    url = make_url(base)
    admin = url.set(drivername="postgresql").render_as_string(hide_password=False)
    name = f"visloc_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield url.set(database=name).render_as_string(hide_password=False)
    finally:
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=["sqlite", "postgresql"])
def db_target(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A database to build into: a SQLite file path, or a PostgreSQL URL."""
    if request.param == "sqlite":
        return str(tmp_path / "map.db")
    return request.getfixturevalue("postgres_url")
