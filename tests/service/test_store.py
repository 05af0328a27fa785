"""The store, the same assertions on both backends: SQLite on a real file and the local
PostgreSQL server (each test in a schema of its own). Group commits from many threads,
durability, isolation, history buckets and the rollup."""

from __future__ import annotations

import sqlite3
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from dcmonitor.service.store import DriveRecord, HistoryRow, SqliteStore, Store, open_store
from serving import PG_URL, pg_schema


class Backend:
    """Opens stores on one database of one kind; each ``open()`` is a new store (a restart)."""

    def __init__(self, kind: str, tmp_path: Path) -> None:
        self.kind = kind
        self.url = f"sqlite:///{tmp_path / 'db.sqlite'}"

    def open(self) -> Store:
        return open_store(self.url)


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request: pytest.FixtureRequest, tmp_path: Path) -> Any:
    b = Backend(request.param, tmp_path)
    if request.param == "sqlite":
        yield b
        return
    with pg_schema() as url:
        b.url = url
        yield b


def _row(t: float) -> HistoryRow:
    return HistoryRow(t, 20.0 + t, t, 80.0, 7.5, True)


def test_concurrent_batches_all_land(backend: Backend) -> None:
    store = backend.open()
    for d in range(8):
        assert store.create_drive(DriveRecord(f"d{d}", {"name": ""}, 1.0, 1.0))

    def write(d: int) -> None:
        for seq in range(50):
            store.commit_batch(f"d{d}", seq, [_row(seq * 2.0), _row(seq * 2.0 + 1)], {"seq": seq})

    with ThreadPoolExecutor(8) as ex:
        list(ex.map(write, range(8)))
    for d in range(8):
        assert len(store.history(f"d{d}", 0.0, 1e9)) == 100
        assert store.checkpoint(f"d{d}") == (49, {"seq": 49})
    store.close()
    # Committed means stored: a store opened afresh sees everything.
    again = backend.open()
    assert sum(len(again.history(f"d{d}", 0.0, 1e9)) for d in range(8)) == 800
    again.close()


def test_sqlite_runs_in_wal_mode(tmp_path: Path) -> None:
    SqliteStore(tmp_path / "db.sqlite").close()
    conn = sqlite3.connect(tmp_path / "db.sqlite")
    assert conn.execute("PRAGMA journal_mode").fetchone() == ("wal",)
    conn.close()


def test_a_failing_write_does_not_sink_its_group(backend: Backend) -> None:
    store = backend.open()
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    assert not store.create_drive(DriveRecord("a", {}, 2.0, 2.0))  # exists: refused, no error
    store.commit_batch("a", 1, [_row(1.0)], {"x": 1})
    assert store.get_drive("a") == DriveRecord("a", {}, 1.0, 1.0)
    assert len(store.history("a", 0, 10)) == 1
    store.close()


def test_delete_removes_history_and_checkpoint(backend: Backend) -> None:
    store = backend.open()
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    store.commit_batch("a", 1, [_row(1.0)], {"x": 1})
    assert store.delete_drive("a")
    assert store.history("a", 0, 10) == []
    assert store.checkpoint("a") is None
    assert not store.delete_drive("a")
    store.close()


def test_sql_buckets_agree_with_the_numpy_reference(backend: Backend) -> None:
    import numpy as np

    from dcmonitor.service.history import downsample

    rng = np.random.default_rng(3)
    rows = _random_rows(rng, np.sort(rng.uniform(0.0, 1000.0, 700)))
    store = backend.open()
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    store.commit_batch("a", 1, rows, {})
    _assert_columns_equal(store.history_buckets("a", 0.0, 1000.0, 37),
                          downsample(rows, 0.0, 1000.0, 37))  # fmt: skip
    store.close()


def _random_rows(rng: Any, t: Any) -> list[HistoryRow]:
    n = t.size
    return [HistoryRow(float(x), float(20 + v), float(v), float(w), float(i), bool(o))
            for x, v, w, i, o in zip(t, rng.normal(40, 5, n), rng.normal(80, 3, n),
                                     rng.uniform(0, 9, n), rng.random(n) > 0.2,
                                     strict=True)]  # fmt: skip


def _assert_columns_equal(got: dict[str, Any], want: dict[str, Any]) -> None:
    import numpy as np

    assert got.keys() == want.keys()
    assert len(got["t"]) == len(want["t"]) > 0
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=1e-12, err_msg=key)


def test_wide_buckets_come_from_the_rollup_and_agree_with_the_reference(
    backend: Backend,
) -> None:
    """Batches that straddle rollup blocks, a replaced row, odd query edges: still exact."""
    import numpy as np

    from dcmonitor.service.history import downsample
    from dcmonitor.service.store import ROLLUP_MIN_BUCKET_S, ROLLUP_S

    rng = np.random.default_rng(4)
    t = 1.7e9 + np.cumsum(rng.uniform(0.5, 1.5, 20_000))  # irregular, about 1 s apart
    rows = _random_rows(rng, t)
    store = backend.open()
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    for seq, k in enumerate(range(0, len(rows), 37)):  # 37 rows: never block-aligned
        store.commit_batch("a", seq, rows[k : k + 37], {})
    rows[500] = HistoryRow(rows[500].t, 999.0, 979.0, -5.0, 99.0, False)  # a new maximum
    store.commit_batch("a", 10_000, [rows[500]], {})
    start, end = float(t[10]) + 3.3, float(t[-10]) - 1.7
    for max_points in (7, 100, int((end - start) / ROLLUP_MIN_BUCKET_S)):
        assert (end - start) / max_points >= ROLLUP_MIN_BUCKET_S
        got = store.history_buckets("a", start, end, max_points)
        _assert_columns_equal(got, downsample(rows, start, end, max_points, block_s=ROLLUP_S))
        assert max(got["temperature_c_max"]) == 999.0
    # Narrow buckets are read from the rows themselves, edges exact.
    got = store.history_buckets("a", start, start + 3600.0, 1000)
    _assert_columns_equal(got, downsample(rows, start, start + 3600.0, 1000))
    store.close()


def test_an_older_file_gets_its_rollup_built_on_open(tmp_path: Path) -> None:
    import numpy as np

    from dcmonitor.service.history import downsample
    from dcmonitor.service.store import ROLLUP_S

    rng = np.random.default_rng(5)
    rows = _random_rows(rng, 1.7e9 + np.arange(5000.0))
    store = SqliteStore(tmp_path / "db.sqlite")
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    store.commit_batch("a", 1, rows, {})
    store.close()
    conn = sqlite3.connect(tmp_path / "db.sqlite")  # as a file from before the rollup
    conn.execute("DROP TABLE history_rollup")
    conn.execute("PRAGMA user_version = 0")
    conn.commit()
    conn.close()
    store = SqliteStore(tmp_path / "db.sqlite")
    got = store.history_buckets("a", rows[0].t, rows[-1].t, 50)
    _assert_columns_equal(got, downsample(rows, rows[0].t, rows[-1].t, 50, block_s=ROLLUP_S))
    store.close()


def test_tokens_events_and_ingest_counters(backend: Backend) -> None:
    from dcmonitor.service.auth import new_token
    from dcmonitor.service.store import DataEvent

    store = backend.open()
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    store.commit_batch("a", 7, [_row(1.0)], {"x": 1}, samples=250,
                       events=[DataEvent(1.0, "seq_gap", {"missing_from_seq": 3})])  # fmt: skip
    store.commit_batch("a", 8, [_row(2.0)], {"x": 2}, samples=250)
    stats = store.ingest_stats("a")
    assert stats is not None and (stats.last_seq, stats.batches, stats.samples) == (8, 2, 500)
    assert store.events("a", 0.0, 10.0) == [DataEvent(1.0, "seq_gap", {"missing_from_seq": 3})]
    token, rec = new_token("gateway", ("a", "b"), "line 2")
    store.create_token(rec)
    assert store.token_by_digest(rec.digest) == rec
    assert store.revoke_token(rec.id, 5.0) and not store.revoke_token(rec.id, 6.0)
    assert store.list_tokens()[0].revoked_at == 5.0
    store.close()


def test_retention_keeps_recent_rows_and_the_rollup_longer(backend: Backend) -> None:
    store = backend.open()
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    t = [1000.0 + 7.0 * k for k in range(200)]  # 1000 .. 2393 s
    store.commit_batch("a", 1, [_row(x) for x in t], {})
    rows, blocks = store.purge(history_before=2000.0, rollup_before=1500.0)
    assert rows == sum(x < 2000.0 for x in t)
    kept = store.history("a", 0.0, 1e9)
    assert [r.t for r in kept] == [x for x in t if x >= 2000.0]
    # Blocks ending at or before 1500 s are gone; the others still answer for long spans.
    assert blocks == 50  # blocks 100..149 (1000 s .. 1500 s)
    wide = store.history_buckets("a", 1000.0, 2400.0, 10)
    assert sum(wide["n"]) == sum(x >= 1500.0 for x in t)
    store.close()


def test_postgresql_store_recovers_from_lost_connections() -> None:
    """A database restart (here: every connection of the store terminated) costs at most
    the write in flight (a StoreError, so not acknowledged); reads retry on their own."""
    import psycopg

    from dcmonitor.service.store import StoreError

    with pg_schema() as url:
        store = open_store(url)
        store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
        store.commit_batch("a", 1, [_row(1.0)], {"x": 1})
        assert store.checkpoint("a") == (1, {"x": 1})  # a reader connection exists now
        with psycopg.connect(PG_URL, autocommit=True) as c:
            killed = c.execute("SELECT pg_terminate_backend(pid) FROM pg_stat_activity"
                               " WHERE application_name = 'dcmonitor'").fetchall()  # fmt: skip
        assert len(killed) >= 2  # the writer and the reader
        assert store.checkpoint("a") == (1, {"x": 1})  # the read is retried afresh
        try:
            store.commit_batch("a", 2, [_row(2.0)], {"x": 2})
        except StoreError:
            store.commit_batch("a", 2, [_row(2.0)], {"x": 2})  # the gateway's retry
        stats = store.ingest_stats("a")
        assert stats is not None and (stats.last_seq, stats.batches) == (2, 2)
        store.close()
