"""Scale-out tests run real processes on this machine (see ``cluster.py``)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from cluster import Cluster
from serving import pg_schema


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    with pg_schema() as url:
        c = Cluster(tmp_path, url)
        try:
            yield c
        finally:
            c.close()
