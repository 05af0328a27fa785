"""Service tests run the real app on a real SQLite file in a temporary folder."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from dcmonitor.service.app import create_app
from dcmonitor.service.settings import Settings
from serving import ServeProcess


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'dcmonitor.db'}"


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(database_url=db_url))) as c:
        yield c


@pytest.fixture
def live_server(tmp_path: Path) -> Iterator[str]:
    """`dcmonitor serve` as a real process on a free port; yields its base URL."""
    server = ServeProcess(tmp_path / "live.db").start()
    try:
        yield server.url
    finally:
        server.stop()
