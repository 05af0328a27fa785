"""The store, the same assertions on both backends: SQLite on a real file and the local
PostgreSQL server (each test in a schema of its own). Group commits from many threads,
durability, isolation, history buckets and the rollup."""

from __future__ import annotations

import math
import sqlite3
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from dcmonitor.service.store import (
    DataEvent,
    DriveRecord,
    HistoryRow,
    SqliteStore,
    Store,
    open_store,
)
from dcmonitor.service.store.postgres import SCHEMA_VERSION as PG_SCHEMA_VERSION
from dcmonitor.service.store.sqlite import SCHEMA_VERSION as SQLITE_SCHEMA_VERSION
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S
from serving import PG_URL, held_writers_turn, pg_schema

#: History stamps a day back, on a whole hour (rollup blocks fall where the tests say).
T0 = float(int(RECENT_EPOCH_S) // 3600 * 3600)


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
    return HistoryRow(t, 20.0 + t, t, 80.0, 7.5, True, 1.5)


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


def test_sqlite_writers_take_turns_by_the_lock_file(tmp_path: Path) -> None:
    """A write waits while another process holds the writers' turn, and lands once it is
    released (the processes of a sharded service share one file)."""
    import threading

    db = tmp_path / "db.sqlite"
    store = SqliteStore(db)
    try:
        with held_writers_turn(db) as release:
            done = threading.Event()

            def write() -> None:
                store.create_drive(DriveRecord("turn", {"name": ""}, 1.0, 1.0))
                done.set()

            writer = threading.Thread(target=write)
            writer.start()
            assert not done.wait(1.0)  # the other process's turn: not committed meanwhile
            assert store.get_drive("turn") is None
            release()
            assert done.wait(30)  # released: the write lands
            writer.join()
            assert store.get_drive("turn") is not None
    finally:
        store.close()


def test_a_write_that_may_not_block_declines_while_another_writer_is_at_it(
    tmp_path: Path,
) -> None:
    """``write_now(block=False)`` (the event loop's) writes nothing and says so while another
    process has the writers' turn or the store's own writer is busy, and commits after."""
    from concurrent.futures import Future

    db = tmp_path / "db.sqlite"
    store = SqliteStore(db)
    store.create_drive(DriveRecord("a", {"name": ""}, 1.0, 1.0))

    def batch(seq: int) -> list[tuple[Any, Future[Any]]]:
        return [(store.prepare_batch("a", seq, [_row(T0 + seq)], {"seq": seq}), Future())]

    try:
        with held_writers_turn(db) as release:
            first = batch(1)
            assert store.write_now(first, block=False) is False
            assert not first[0][1].done() and store.checkpoint("a") is None
            release()
            deadline = time.monotonic() + 30
            while not store.write_now(first, block=False):  # the holder exits
                assert time.monotonic() < deadline
                time.sleep(0.01)
            assert first[0][1].result(timeout=0) is None
            assert store.checkpoint("a") == (1, {"seq": 1})
        with store._wlock:  # type: ignore[attr-defined]  # the writer thread at a group
            assert store.write_now(batch(2), block=False) is False
        assert store.checkpoint("a") == (1, {"seq": 1})
    finally:
        store.close()


def test_a_turn_held_too_long_is_not_waited_for(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A process stopped in its turn (a debugger, SIGSTOP) does not stop the others' writes
    for good: after ``TURN_WAIT_S`` they commit under SQLite's own lock."""
    from dcmonitor.service.store import sqlite as sqlite_store

    monkeypatch.setattr(sqlite_store, "TURN_WAIT_S", 0.5)
    db = tmp_path / "db.sqlite"
    store = SqliteStore(db)
    try:
        with held_writers_turn(db):
            t0 = time.monotonic()
            store.create_drive(DriveRecord("late", {"name": ""}, 1.0, 1.0))  # still held
            assert time.monotonic() - t0 >= 0.5  # it waited its turn that long first
            assert store.get_drive("late") is not None
    finally:
        store.close()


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
    """Random rows; one in ten without a temperature standard deviation, as rows stored by
    a version before it was recorded."""
    n = t.size
    sd = [
        float(s) if keep else None
        for s, keep in zip(rng.uniform(0.1, 10.0, n), rng.random(n) > 0.1, strict=True)
    ]
    return [HistoryRow(float(x), float(20 + v), float(v), float(w), float(i), bool(o), s)
            for x, v, w, i, o, s in zip(t, rng.normal(40, 5, n), rng.normal(80, 3, n),
                                        rng.uniform(0, 9, n), rng.random(n) > 0.2, sd,
                                        strict=True)]  # fmt: skip


def _floats(values: list[Any]) -> Any:
    import numpy as np

    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def _assert_columns_equal(got: dict[str, Any], want: dict[str, Any]) -> None:
    import numpy as np

    assert got.keys() == want.keys()
    assert len(got["t"]) == len(want["t"]) > 0
    for key in want:
        # None (no row of the bucket has the value) must be None on both sides.
        np.testing.assert_allclose(_floats(got[key]), _floats(want[key]), rtol=1e-12,
                                   err_msg=key)  # fmt: skip


def test_wide_buckets_come_from_the_rollup_and_agree_with_the_reference(
    backend: Backend,
) -> None:
    """Batches that straddle rollup blocks, a replaced row, odd query edges: still exact."""
    import numpy as np

    from dcmonitor.service.history import downsample
    from dcmonitor.service.store import ROLLUP_MIN_BUCKET_S, ROLLUP_S

    rng = np.random.default_rng(4)
    t = T0 + np.cumsum(rng.uniform(0.5, 1.5, 20_000))  # irregular, about 1 s apart
    rows = _random_rows(rng, t)
    store = backend.open()
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    for seq, k in enumerate(range(0, len(rows), 37)):  # 37 rows: never block-aligned
        store.commit_batch("a", seq, rows[k : k + 37], {})
    rows[500] = HistoryRow(rows[500].t, 999.0, 979.0, -5.0, 99.0, False, 0.5)  # a new maximum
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
    rows = _random_rows(rng, T0 + np.arange(5000.0))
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


def test_a_bucket_reports_the_rms_of_its_rows_standard_deviations(backend: Backend) -> None:
    """sqrt of the mean variance, not the mean standard deviation; rows without one (stored
    by an older version) left out, and None for a bucket that has none, from the rows and
    from the rollup alike."""
    import math

    store = backend.open()
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    sd = [None if k == 5 else (3.0 if k % 2 == 0 else 4.0) for k in range(80)]
    rows = [HistoryRow(1000.0 + k, 60.0, 40.0, 80.0, 7.5, True, s) for k, s in enumerate(sd)]
    rows += [HistoryRow(2000.0 + k, 60.0, 40.0, 80.0, 7.5, True) for k in range(80)]  # no sd
    store.commit_batch("a", 1, rows, {})
    # 40 rows of 3 K and 39 of 4 K: sqrt((40*9 + 39*16)/79) = 3.53 K, the mean is 3.49 K.
    rms = math.sqrt((40 * 9.0 + 39 * 16.0) / 79)
    assert rms != pytest.approx((40 * 3.0 + 39 * 4.0) / 79)
    narrow = store.history_buckets("a", 1000.0, 1039.0, 1)  # 39 s: from the rows
    assert narrow["temperature_sd_k"] == [pytest.approx(math.sqrt((20 * 9.0 + 19 * 16.0) / 39),
                                                        rel=1e-12)]  # fmt: skip
    assert narrow["n"] == [40]
    wide = store.history_buckets("a", 1000.0, 1079.9, 1)  # 80 s: from the rollup
    assert wide["n"] == [80]
    assert wide["temperature_sd_k"] == [pytest.approx(rms, rel=1e-12)]
    assert store.history_buckets("a", 2000.0, 2039.0, 1)["temperature_sd_k"] == [None]
    assert store.history_buckets("a", 2000.0, 2079.9, 1)["temperature_sd_k"] == [None]
    assert [r.temperature_sd_k for r in store.history("a", 1000.0, 1006.0)] == sd[:7]
    # A duty forecast's columns: the rows' own, in time order, as arrays.
    t, i, w = store.duty("a", 1000.0, 2010.0)
    rows_in = store.history("a", 1000.0, 2010.0)
    assert t.tolist() == [r.t for r in rows_in] and t.size == 91
    assert i.tolist() == [r.current_rms_a for r in rows_in]
    assert w.tolist() == [r.speed_rad_s for r in rows_in]
    assert all(x.size == 0 for x in store.duty("a", 5000.0, 6000.0))
    store.close()


def _schema_2_tables(kind: str) -> list[str]:
    """The history tables as schema 2 (the version before the temperature's standard
    deviation) created them, word for word but for the float type."""
    f, suffix = ("REAL", " WITHOUT ROWID") if kind == "sqlite" else ("DOUBLE PRECISION", "")
    i = "INTEGER" if kind == "sqlite" else "BIGINT"
    stats = ", ".join(
        f"{q}_{s} {f}"
        for q in ("temperature_c", "rise_k", "speed_rad_s", "current_rms_a")
        for s in ("sum", "min", "max")
    )
    return [
        f"CREATE TABLE history (drive_id TEXT NOT NULL, t {f} NOT NULL, temperature_c {f} NOT"
        f" NULL, rise_k {f} NOT NULL, speed_rad_s {f} NOT NULL, current_rms_a {f} NOT NULL,"
        f" observable INTEGER NOT NULL, PRIMARY KEY (drive_id, t)){suffix}",
        f"CREATE TABLE history_rollup (drive_id TEXT NOT NULL, b {i} NOT NULL, t_last {f} NOT"
        f" NULL, n {i} NOT NULL, {stats}, observable_sum {i} NOT NULL,"
        f" PRIMARY KEY (drive_id, b)){suffix}",
    ]  # fmt: skip


def _fill_schema_2(kind: str, execute: Any, executemany: Any, rows: list[HistoryRow]) -> None:
    """Old rows and their rollup blocks, with the statements of schema 2 (positional)."""
    p = "?" if kind == "sqlite" else "%s"
    executemany(f"INSERT INTO history VALUES ({', '.join([p] * 7)})",
                [("a", r.t, r.temperature_c, r.rise_k, r.speed_rad_s, r.current_rms_a,
                  int(r.observable)) for r in rows])  # fmt: skip
    block = "CAST(t / 10.0 AS INTEGER)" if kind == "sqlite" else "CAST(floor(t / 10.0) AS BIGINT)"
    stats = ", ".join(
        f"SUM({q}), MIN({q}), MAX({q})"
        for q in ("temperature_c", "rise_k", "speed_rad_s", "current_rms_a")
    )
    execute(f"INSERT INTO history_rollup SELECT drive_id, {block} AS b, MAX(t), COUNT(*),"
            f" {stats}, SUM(observable) FROM history GROUP BY drive_id, b")  # fmt: skip


def test_a_database_of_schema_2_is_upgraded_in_place(backend: Backend) -> None:
    """A SQLite file or PostgreSQL database made by the version before the temperature's
    standard deviation: the store opens it, adds the columns, keeps every old row (without
    a standard deviation) and stores new rows with one; reopening changes nothing more."""
    import numpy as np
    import psycopg

    from dcmonitor.service.history import downsample
    from dcmonitor.service.store import ROLLUP_S

    rng = np.random.default_rng(6)
    t0 = T0
    old = [HistoryRow(r.t, r.temperature_c, r.rise_k, r.speed_rad_s, r.current_rms_a,
                      r.observable) for r in _random_rows(rng, t0 + np.arange(305.0))]  # fmt: skip
    new = _random_rows(rng, t0 + 305.5 + np.arange(300.0))  # block 30 holds old and new rows
    new = [r if r.temperature_sd_k is not None else HistoryRow(
        r.t, r.temperature_c, r.rise_k, r.speed_rad_s, r.current_rms_a, r.observable, 2.0)
        for r in new]  # fmt: skip
    if backend.kind == "sqlite":
        path = Path(backend.url.removeprefix("sqlite:///"))
        conn: Any = sqlite3.connect(path, isolation_level=None)
        for statement in _schema_2_tables("sqlite"):
            conn.execute(statement)
        _fill_schema_2("sqlite", conn.execute, conn.executemany, old)
        conn.execute("PRAGMA user_version = 2")
    else:
        conn = psycopg.connect(backend.url, autocommit=True)
        for statement in _schema_2_tables("postgresql"):
            conn.execute(statement)
        _fill_schema_2("postgresql", conn.execute, conn.cursor().executemany, old)
        conn.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
        conn.execute("INSERT INTO schema_version VALUES (2)")
    conn.close()

    store = backend.open()
    assert store.history("a", 0.0, 2e9) == old
    span = (t0, t0 + 305.0)
    for got, want in ((store.history_buckets("a", *span, 30), downsample(old, *span, 30)),
                      (store.history_buckets("a", *span, 3),
                       downsample(old, *span, 3, block_s=ROLLUP_S))):  # fmt: skip
        _assert_columns_equal(got, want)
        assert set(got["temperature_sd_k"]) == {None}
    store.commit_batch("a", 1, new, {})
    store.close()

    store = backend.open()  # again: nothing left to upgrade, nothing lost
    rows = old + new
    assert store.history("a", 0.0, 2e9) == rows
    span = (t0, t0 + 605.5)
    _assert_columns_equal(store.history_buckets("a", *span, 60), downsample(rows, *span, 60))
    wide = store.history_buckets("a", *span, 6)
    _assert_columns_equal(wide, downsample(rows, *span, 6, block_s=ROLLUP_S))
    assert wide["temperature_sd_k"][0] is None and None not in wide["temperature_sd_k"][3:]
    store.close()
    if backend.kind == "sqlite":
        conn = sqlite3.connect(path)
        assert conn.execute("PRAGMA user_version").fetchone() == (SQLITE_SCHEMA_VERSION,)
        columns = {r[1] for r in conn.execute("PRAGMA table_info(history_rollup)").fetchall()}
    else:
        conn = psycopg.connect(backend.url, autocommit=True)
        assert conn.execute("SELECT version FROM schema_version").fetchall() == [
            (PG_SCHEMA_VERSION,)
        ]
        # 5: the scale-out partitions table, empty until a worker takes a partition.
        assert conn.execute("SELECT count(*) FROM partitions").fetchone() == (0,)
        columns = {r[0] for r in conn.execute(
            "SELECT column_name FROM information_schema.columns WHERE table_name ="
            " 'history_rollup' AND table_schema = current_schema()").fetchall()}  # fmt: skip
    conn.close()
    added = {"temperature_var_sum", "temperature_var_n", "implausible_sum", "implausible_n"}
    assert added <= columns


def test_a_reconfiguration_and_its_event_land_together(backend: Backend) -> None:
    from dcmonitor.service.store import DataEvent

    store = backend.open()
    store.create_drive(DriveRecord("a", {"name": "old"}, 1.0, 1.0))
    event = DataEvent(2.0, "commissioned", {"changes": {"Ra0": [3.43, 3.5]}})
    assert store.update_drive(DriveRecord("a", {"name": "new"}, 1.0, 2.0), [event])
    rec = store.get_drive("a")
    assert rec is not None and rec.config == {"name": "new"} and rec.updated_at == 2.0
    assert store.events("a", 0.0, 10.0) == [event]
    store.update_drive(DriveRecord("a", {"name": "newer"}, 1.0, 3.0))  # no events: none added
    assert store.events("a", 0.0, 10.0) == [event]
    store.close()


@pytest.mark.parametrize("checkpointing", [False, True])
def test_sqlite_log_is_checkpointed_by_the_writer_thread_not_by_the_committer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, checkpointing: bool
) -> None:
    """The event loop commits inline and must not stop for a checkpoint of the write-ahead
    log (SQLite's own would come in a commit at 1000 pages): with the writer thread's
    checkpoints off, the log holds every frame written; with them on (every 50 ms here),
    once one has run the next commit starts the log afresh, and it holds that commit's."""
    from concurrent.futures import Future

    import numpy as np

    from dcmonitor.service.store import sqlite as sqlite_store

    every = 0.05 if checkpointing else None
    monkeypatch.setattr(SqliteStore, "maintain_every_s", every)
    monkeypatch.setattr(sqlite_store, "CHECKPOINT_S", every or float("inf"))
    db = tmp_path / "db.sqlite"
    store = SqliteStore(db)
    drives = [f"d{k}" for k in range(20)]
    for d in drives:
        store.create_drive(DriveRecord(d, {"name": ""}, 1.0, 1.0))
    snap = {"x": np.zeros(5), "P": np.eye(5), "note": "x" * 2000}  # a checkpoint's size

    def commit(seq: int) -> None:  # a group of 20 batches, as an event loop commits them
        group = [(store.prepare_batch(d, seq, [_row(T0 + seq)], snap), Future())
                 for d in drives]  # fmt: skip
        assert store.write_now(group)

    try:
        for seq in range(150):
            commit(seq)
        if checkpointing:  # until the writer thread has checkpointed what was written
            deadline = time.monotonic() + 30
            while store._written:  # type: ignore[attr-defined]
                assert time.monotonic() < deadline, "no checkpoint by the writer thread"
                time.sleep(0.01)
        commit(150)
        with sqlite3.connect(db) as probe:  # (busy, frames in the log, frames checkpointed)
            _, frames, _ = probe.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()
        # About 40 frames a commit: all 151 commits' (6000), or the last one's.
        assert (frames < 200) if checkpointing else (frames > 2000)
        assert all(store.checkpoint(d)[0] == 150 for d in drives)  # type: ignore[index]
    finally:
        store.close()


def test_a_batch_committed_again_at_its_stream_position_is_written_once(
    backend: Backend,
) -> None:
    """A scale-out worker retries a batch whose commit's outcome it could not know (the
    connection lost at COMMIT): if the first one landed, the partition's position says so,
    and the retry writes nothing, neither rows, counts, alarm changes nor events; the
    same holds for a refused batch's event. Another epoch's write is still fenced."""
    from dcmonitor.service.store import AlarmUpdate, DataEvent, Fenced, StreamPosition

    store = backend.open()
    try:
        store.create_drive(DriveRecord("a", {"name": ""}, 1.0, 1.0))
        assert store.claim_partition(3, "worker-1", 1) == 0
        pos = StreamPosition(3, 10, 1)
        alarm = AlarmUpdate("temperature", "warning", 52.0, 50.0, T0)
        event = DataEvent(T0, "data_implausible", {"reason": "test"})
        for _ in range(2):  # the batch, then its retry (prepared afresh, as re-applied)
            store.submit(store.prepare_batch("a", 1, [_row(T0)], {"seq": 1}, [alarm], 1000,
                                             [event], pos)).result()  # fmt: skip
        refused = DataEvent(T0 + 1, "batch_refused", {"status": 422})
        for _ in range(2):
            store.submit(store.position_write(StreamPosition(3, 11, 1), "a", [refused])).result()
        stats = store.ingest_stats("a")
        assert stats is not None and (stats.last_seq, stats.batches, stats.samples) == (1, 1, 1000)
        assert len(store.history("a", T0 - 1, T0 + 1)) == 1
        assert [a.kind for a in store.alarms(drive_id="a")] == ["temperature"]
        kinds = [e.kind for e in store.events("a", T0 - 1, T0 + 2)]
        assert sorted(kinds) == ["batch_refused", "data_implausible"]
        with pytest.raises(Fenced):  # a worker whose lease was taken over
            store.submit(store.prepare_batch("a", 2, [_row(T0 + 2)], {"seq": 2}, [], 1000, [],
                                             StreamPosition(3, 12, 0))).result()  # fmt: skip
        assert store.ingest_stats("a").last_seq == 1  # type: ignore[union-attr]
    finally:
        store.close()


def test_a_partition_of_a_stream_made_anew_starts_afresh(backend: Backend) -> None:
    """NATS lost its files and made the stream and the lease bucket anew: the position and
    epoch recorded for the old stream are dropped when a worker takes the partition with
    the new stream's identity. The old stream's worker is fenced even where its epoch
    equals the new one's (the new bucket's revisions repeat the old's). A row recorded
    before identities existed ('') is taken to be of the present stream."""
    from dcmonitor.service.store import Fenced, StreamPosition

    store = backend.open()
    try:
        store.create_drive(DriveRecord("a", {"name": ""}, 1.0, 1.0))
        assert store.claim_partition(0, "w1", 5) == 0  # no identity: as recorded before
        store.submit(store.position_write(StreamPosition(0, 40, 5))).result()
        assert store.claim_partition(0, "w1", 6, "s1") == 40  # '' taken to be s1's
        store.submit(store.position_write(StreamPosition(0, 90, 6, "s1"))).result()
        with pytest.raises(Fenced):
            store.claim_partition(0, "w2", 6, "s1")  # the same stream: epochs still count
        # The stream made anew numbers from 1: a lease revision of 6 again, messages from 1.
        assert store.claim_partition(0, "w2", 6, "s2") == 0
        with pytest.raises(Fenced):  # the old stream's worker, unaware, with the same epoch
            store.submit(store.position_write(StreamPosition(0, 91, 6, "s1"))).result()
        store.submit(store.position_write(StreamPosition(0, 1, 6, "s2"))).result()
        assert store.claim_partition(0, "w3", 7, "s2") == 1
    finally:
        store.close()


def test_a_batch_for_a_drive_deleted_or_made_anew_writes_only_its_position(
    backend: Backend,
) -> None:
    """A scale-out worker applied a batch for the drive as created at 1.0; an API node
    deleted the drive meanwhile, and created it anew. The batch's commit moves the
    partition's position and writes nothing of the former drive into the new one: no
    row, count, checkpoint, alarm nor event. A batch for the new record is written, and
    a write without a record's time (the embedded service's) is not checked."""
    from dcmonitor.service.store import AlarmUpdate, DataEvent, StreamPosition

    store = backend.open()
    try:
        store.create_drive(DriveRecord("a", {"name": ""}, 1.0, 1.0))
        store.create_drive(DriveRecord("b", {"name": ""}, 1.0, 1.0))
        assert store.claim_partition(0, "w1", 1) == 0
        alarm = AlarmUpdate("temperature", "warning", 52.0, 50.0, T0)
        event = DataEvent(T0, "data_implausible", {"reason": "test"})
        first = store.prepare_batch("a", 0, [_row(T0)], {"seq": 0}, [], 1000, [],
                                    StreamPosition(0, 1, 1), created_at=1.0)  # fmt: skip
        store.submit(first).result()
        assert store.delete_drive("a")
        store.submit(store.prepare_batch("a", 1, [_row(T0 + 1)], {"seq": 1}, [alarm], 1000,
                                         [event], StreamPosition(0, 2, 1),
                                         created_at=1.0)).result()  # fmt: skip
        assert store.ingest_stats("a") is None and store.history("a", T0 - 1, T0 + 9) == []
        assert store.create_drive(DriveRecord("a", {"name": "new"}, 2.0, 2.0))
        # One group: the former drive's batch, b's, and the new drive's first.
        writes = [store.prepare_batch("a", 2, [_row(T0 + 2)], {"seq": 2}, [alarm], 1000,
                                      [event], StreamPosition(0, 3, 1), created_at=1.0),
                  store.prepare_batch("b", 0, [_row(T0 + 2)], {"seq": 0}, [], 1000, [],
                                      StreamPosition(0, 4, 1), created_at=1.0),
                  store.prepare_batch("a", 0, [_row(T0 + 3)], {"seq": 0}, [], 500, [],
                                      StreamPosition(0, 5, 1), created_at=2.0)]  # fmt: skip
        for f in [store.submit(w) for w in writes]:
            f.result()
        stats = store.ingest_stats("a")
        assert stats is not None and (stats.last_seq, stats.batches, stats.samples) == (0, 1, 500)
        assert [r.t for r in store.history("a", T0 - 1, T0 + 9)] == [T0 + 3]
        assert store.checkpoint("a") == (0, {"seq": 0})
        assert store.alarms(drive_id="a") == [] and store.events("a", T0 - 1, T0 + 9) == []
        assert store.ingest_stats("b").batches == 1  # type: ignore[union-attr]
        assert store.claim_partition(0, "w2", 2) == 5  # every position moved
        store.commit_batch("a", 1, [_row(T0 + 4)], {"seq": 1})  # embedded: no record time
        assert store.ingest_stats("a").last_seq == 1  # type: ignore[union-attr]
    finally:
        store.close()


def test_a_reconfiguration_read_before_the_drive_was_made_anew_changes_nothing(
    backend: Backend,
) -> None:
    from dcmonitor.service.store import DataEvent

    store = backend.open()
    try:
        store.create_drive(DriveRecord("a", {"name": "old"}, 1.0, 1.0))
        assert store.delete_drive("a")
        store.create_drive(DriveRecord("a", {"name": "new"}, 2.0, 2.0))
        event = DataEvent(3.0, "commissioned", {"changes": {}})
        assert not store.update_drive(DriveRecord("a", {"name": "stale"}, 1.0, 3.0), [event])
        rec = store.get_drive("a")
        assert rec is not None and rec.config == {"name": "new"} and rec.updated_at == 2.0
        assert store.events("a", 0.0, 10.0) == []
    finally:
        store.close()


def test_postgres_a_delete_waits_for_a_workers_commit_for_the_drive_and_removes_it(
    tmp_path: Path,
) -> None:
    """The race the record's lock settles: a worker's transaction has written a batch of
    the drive and not yet committed when an API node deletes the drive. The delete waits
    for it and then removes what it wrote too: no row outlives the drive."""
    from dcmonitor.service.store import StreamPosition
    from dcmonitor.service.store.postgres import PostgresStore, _PgConn
    from dcmonitor.service.store.sql import _BatchWrite

    with pg_schema() as url:
        store = open_store(url)
        assert isinstance(store, PostgresStore)
        worker = store._connect()
        try:
            store.create_drive(DriveRecord("a", {"name": ""}, 1.0, 1.0))
            assert store.claim_partition(0, "w1", 1) == 0
            write = store.prepare_batch("a", 0, [_row(T0)], {"seq": 0}, [], 1000, [],
                                        StreamPosition(0, 1, 1), created_at=1.0)  # fmt: skip
            assert isinstance(worker, _PgConn) and isinstance(write, _BatchWrite)
            worker.execute("BEGIN")
            write(worker)  # written, not committed
            with ThreadPoolExecutor(1) as ex:
                deleting = ex.submit(store.delete_drive, "a")
                time.sleep(0.5)
                assert not deleting.done(), "the delete did not wait for the worker's commit"
                worker.execute("COMMIT")
                assert deleting.result(timeout=10)
            assert store.ingest_stats("a") is None and store.history("a", T0 - 1, T0 + 1) == []
            assert store.checkpoint("a") is None
        finally:
            worker.close()
            store.close()


def test_a_snapshot_is_saved_between_batches_only_at_its_seq(backend: Backend) -> None:
    store = backend.open()
    try:
        store.create_drive(DriveRecord("a", {"name": ""}, 1.0, 1.0))
        assert not store.save_snapshot("a", 0, {"armed": True})  # no checkpoint yet
        store.commit_batch("a", 3, [_row(T0)], {"seq": 3}, samples=10)
        assert store.save_snapshot("a", 3, {"seq": 3, "armed": True})
        assert store.checkpoint("a") == (3, {"seq": 3, "armed": True})
        assert not store.save_snapshot("a", 2, {"stale": True})  # a batch after it is in
        assert store.checkpoint("a") == (3, {"seq": 3, "armed": True})
        stats = store.ingest_stats("a")
        assert stats is not None and (stats.batches, stats.samples) == (1, 10)  # not counted
    finally:
        store.close()


def test_events_are_recorded_only_for_the_record_they_were_made_for(backend: Backend) -> None:
    """An event of a drive with no batch yet (a declared cold start): recorded where the
    record is still the one with that creation time, not for a drive deleted or created
    anew under its id."""
    store = backend.open()
    try:
        store.create_drive(DriveRecord("a", {"name": ""}, 1.0, 1.0))
        ev = DataEvent(T0, "cold_declared", {"n": 1})
        assert store.record_events("a", 1.0, [ev])
        assert not store.record_events("a", 2.0, [DataEvent(T0 + 1, "cold_declared", {})])
        assert not store.record_events("b", 1.0, [DataEvent(T0 + 2, "cold_declared", {})])
        assert store.events("a", 0.0, math.inf) == [ev]
        assert store.delete_drive("a")
        assert not store.record_events("a", 1.0, [ev]) and store.events("a", 0.0, math.inf) == []
    finally:
        store.close()


def test_retention_keeps_what_says_where_the_calibration_stands(backend: Backend) -> None:
    """A declaration is all a drive with no batch has of its arm, and the calibration
    events are what its calibration status is read from: the retention purge keeps them
    (few a year) while the other events age with the history."""
    store = backend.open()
    try:
        store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
        old = [DataEvent(100.0, "cold_declared", {}), DataEvent(101.0, "time_gap", {}),
               DataEvent(400.0, "calibration", {"factor": 1.06}),
               DataEvent(500.0, "data_implausible", {})]  # fmt: skip
        assert store.record_events("a", 1.0, old)
        store.commit_batch("a", 0, [_row(3000.0)], {"seq": 0})
        store.purge(history_before=2000.0, rollup_before=0.0)
        kept = [e.kind for e in store.events("a", 0.0, math.inf)]
        assert kept == ["cold_declared", "calibration"]
    finally:
        store.close()


def test_calibration_events_come_in_the_order_they_were_recorded(backend: Backend) -> None:
    """An admin's declaration carries the server's clock, a calibration the samples': the
    status reads them in the order they happened, not by their stamps."""
    store = backend.open()
    try:
        store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
        assert store.record_events("a", 1.0, [DataEvent(1000.0, "cold_declared", {})])
        late = [DataEvent(990.0, "calibration", {"factor": 1.0}),
                DataEvent(991.0, "time_gap", {})]  # fmt: skip
        assert store.record_events("a", 1.0, late)
        kinds = ("cold_declared", "calibration")
        assert [e.kind for e in store.events_of_kinds("a", kinds)] == list(kinds)
        assert [e.kind for e in store.events("a", 0.0, math.inf)][0] == "calibration"
    finally:
        store.close()


def test_a_write_queued_after_close_fails_at_once(backend: Backend) -> None:
    """A write that reaches a closed store (an event loop's group handed over during
    shutdown) is refused, not left waiting for a writer thread that has ended."""
    from dcmonitor.service.store import StoreError

    store = backend.open()
    store.create_drive(DriveRecord("a", {"name": ""}, 1.0, 1.0))
    store.close()
    fut = store.submit(store.prepare_batch("a", 1, [_row(T0)], {"seq": 1}))
    assert isinstance(fut.exception(timeout=5), StoreError)
