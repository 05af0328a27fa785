"""The SQLite store on a real file: group commits from many threads, durability, isolation."""

from __future__ import annotations

import sqlite3
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from dcmonitor.service.store import DriveRecord, HistoryRow, SqliteStore


def _row(t: float) -> HistoryRow:
    return HistoryRow(t, 20.0 + t, t, 80.0, 7.5, True)


def test_concurrent_batches_all_land(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path / "db.sqlite")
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
    # Committed means on disk: a fresh connection sees everything.
    conn = sqlite3.connect(tmp_path / "db.sqlite")
    assert conn.execute("SELECT COUNT(*) FROM history").fetchone() == (800,)
    assert conn.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def test_a_failing_write_does_not_sink_its_group(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path / "db.sqlite")
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    assert not store.create_drive(DriveRecord("a", {}, 2.0, 2.0))  # exists: refused, no error
    store.commit_batch("a", 1, [_row(1.0)], {"x": 1})
    assert store.get_drive("a") == DriveRecord("a", {}, 1.0, 1.0)
    assert len(store.history("a", 0, 10)) == 1
    store.close()


def test_delete_removes_history_and_checkpoint(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path / "db.sqlite")
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    store.commit_batch("a", 1, [_row(1.0)], {"x": 1})
    assert store.delete_drive("a")
    assert store.history("a", 0, 10) == []
    assert store.checkpoint("a") is None
    assert not store.delete_drive("a")
    store.close()


def test_sql_buckets_agree_with_the_numpy_reference(tmp_path: Path) -> None:
    import numpy as np

    from dcmonitor.service.history import downsample

    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 1000.0, 700))
    rows = [HistoryRow(float(x), float(20 + v), float(v), float(w), float(i), bool(o))
            for x, v, w, i, o in zip(t, rng.normal(40, 5, t.size), rng.normal(80, 3, t.size),
                                     rng.uniform(0, 9, t.size), rng.random(t.size) > 0.2,
                                     strict=True)]  # fmt: skip
    store = SqliteStore(tmp_path / "db.sqlite")
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    store.commit_batch("a", 1, rows, {})
    got = store.history_buckets("a", 0.0, 1000.0, 37)
    want = downsample(rows, 0.0, 1000.0, 37)
    assert got.keys() == want.keys()
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=1e-12, err_msg=key)
    store.close()
