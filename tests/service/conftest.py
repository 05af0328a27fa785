"""Service tests run the real app on a real SQLite file in a temporary folder."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from serving import ServeProcess, api_client, authorized, pg_schema


@pytest.fixture(params=["sqlite", "postgresql"])
def store_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A database URL of each kind: an SQLite file, and a fresh schema of the local
    PostgreSQL server."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'db.sqlite'}"
        return
    with pg_schema() as url:
        yield url


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'dcmonitor.db'}"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    """The app on a real SQLite file, with an admin token."""
    with api_client(db_url) as c:
        yield authorized(c)


@pytest.fixture
def live_server(tmp_path: Path) -> Iterator[ServeProcess]:
    """`dcmonitor serve` as a real process on a free port, with an admin token."""
    server = ServeProcess(tmp_path / "live.db").start()
    try:
        yield server
    finally:
        server.close()
