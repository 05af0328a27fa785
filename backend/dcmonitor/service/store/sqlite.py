"""SQLite store: WAL, one writer thread fed by a queue with group commits, readers on their own.

Every write goes through the writer thread; a caller waits until the
transaction holding its write has committed, so an acknowledgement means the
data is on disk. Writes that arrive together share one commit.
"""

from __future__ import annotations

import json
import math
import queue
import sqlite3
import threading
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

from dcmonitor.service.store.base import (
    AlarmRecord,
    AlarmUpdate,
    DataEvent,
    DriveRecord,
    HistoryRow,
    IngestStats,
    StoreError,
    TokenRecord,
)

T = TypeVar("T")
_SCHEMA = """
CREATE TABLE IF NOT EXISTS drives (
    id TEXT PRIMARY KEY, config TEXT NOT NULL, created_at REAL NOT NULL, updated_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS history (
    drive_id TEXT NOT NULL, t REAL NOT NULL, temperature_c REAL NOT NULL, rise_k REAL NOT NULL,
    speed_rad_s REAL NOT NULL, current_rms_a REAL NOT NULL, observable INTEGER NOT NULL,
    PRIMARY KEY (drive_id, t)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS checkpoints (
    drive_id TEXT PRIMARY KEY, seq INTEGER NOT NULL, snapshot TEXT NOT NULL,
    batches INTEGER NOT NULL DEFAULT 0, samples INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, drive_id TEXT NOT NULL, t REAL NOT NULL,
    kind TEXT NOT NULL, detail TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS events_drive_t ON events (drive_id, t);
CREATE TABLE IF NOT EXISTS alarms (
    id INTEGER PRIMARY KEY AUTOINCREMENT, drive_id TEXT NOT NULL, kind TEXT NOT NULL,
    level TEXT NOT NULL, value REAL NOT NULL, threshold REAL NOT NULL, raised_at REAL NOT NULL,
    cleared_at REAL, acked_by TEXT, acked_at REAL
);
CREATE INDEX IF NOT EXISTS alarms_active ON alarms (cleared_at, drive_id);
CREATE TABLE IF NOT EXISTS tokens (
    id TEXT PRIMARY KEY, digest TEXT NOT NULL UNIQUE, role TEXT NOT NULL, drives TEXT NOT NULL,
    label TEXT NOT NULL, created_at REAL NOT NULL, revoked_at REAL
);
CREATE TABLE IF NOT EXISTS history_rollup (
    drive_id TEXT NOT NULL, b INTEGER NOT NULL, t_last REAL NOT NULL, n INTEGER NOT NULL,
    temperature_c_sum REAL, temperature_c_min REAL, temperature_c_max REAL,
    rise_k_sum REAL, rise_k_min REAL, rise_k_max REAL,
    speed_rad_s_sum REAL, speed_rad_s_min REAL, speed_rad_s_max REAL,
    current_rms_a_sum REAL, current_rms_a_min REAL, current_rms_a_max REAL,
    observable_sum INTEGER NOT NULL,
    PRIMARY KEY (drive_id, b)
) WITHOUT ROWID;
"""
_ALARM_COLS = (
    "id, drive_id, kind, level, value, threshold, raised_at, cleared_at, acked_by, acked_at"
)
_MAX_GROUP = 256  # writes per commit at most
HISTORY_FIELDS = ("temperature_c", "rise_k", "speed_rad_s", "current_rms_a")
_TABLES = ("history", "history_rollup", "checkpoints", "alarms", "events")  # rows keyed by drive_id
#: Block of the history rollup, s: block b holds the rows with ``b*ROLLUP_S <= t < (b+1)*ROLLUP_S``.
ROLLUP_S = 10.0
#: Buckets at least this wide (s) are served from the rollup, their edges rounded to its blocks.
ROLLUP_MIN_BUCKET_S = 4 * ROLLUP_S
_BLOCK = f"CAST(t / {ROLLUP_S!r} AS INTEGER)"  # t > 0 (epoch s): truncation is floor
_ROLLUP_FROM_HISTORY = (
    f"INSERT OR REPLACE INTO history_rollup SELECT drive_id, {_BLOCK} AS b, MAX(t), COUNT(*), "
    + ", ".join(f"SUM({f}), MIN({f}), MAX({f})" for f in HISTORY_FIELDS)
    + ", SUM(observable) FROM history WHERE drive_id = ? AND t >= ? AND t < ?"
    " GROUP BY drive_id, b"
)


def _connect(path: Path) -> sqlite3.Connection:
    conn = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable across process crashes
    conn.execute("PRAGMA busy_timeout=5000")
    return conn


class SqliteStore:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._path = path
        self._writer = _connect(path)
        self._writer.executescript(_SCHEMA)
        _migrate(self._writer)
        self._local = threading.local()
        self._queue: queue.Queue[tuple[Callable[[sqlite3.Connection], Any], Future[Any]] | None]
        self._queue = queue.Queue()
        self._thread = threading.Thread(target=self._write_loop, name="sqlite-writer", daemon=True)
        self._thread.start()

    # -- writer ------------------------------------------------------------------------
    def _write_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            group = [item]
            while len(group) < _MAX_GROUP:
                try:
                    nxt = self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._queue.put(None)
                    break
                group.append(nxt)
            results: list[tuple[Future[Any], Any, BaseException | None]] = []
            try:
                self._writer.execute("BEGIN IMMEDIATE")
                for fn, fut in group:
                    self._writer.execute("SAVEPOINT w")
                    try:
                        results.append((fut, fn(self._writer), None))
                        self._writer.execute("RELEASE w")
                    except Exception as e:  # one bad write must not sink the group
                        self._writer.execute("ROLLBACK TO w")
                        self._writer.execute("RELEASE w")
                        results.append((fut, None, e))
                self._writer.execute("COMMIT")
            except sqlite3.Error as e:
                for _, fut in group:
                    fut.set_exception(StoreError(f"sqlite write failed: {e}"))
                continue
            for fut, value, err in results:
                if err is None:
                    fut.set_result(value)
                else:
                    fut.set_exception(err)

    def _write(self, fn: Callable[[sqlite3.Connection], T]) -> T:
        fut: Future[T] = Future()
        self._queue.put((fn, fut))
        return fut.result()

    def _reader(self) -> sqlite3.Connection:
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            conn = _connect(self._path)
            self._local.conn = conn
        return conn

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10)
        self._writer.close()

    # -- drives ------------------------------------------------------------------------
    def create_drive(self, record: DriveRecord) -> bool:
        def fn(c: sqlite3.Connection) -> bool:
            cur = c.execute(
                "INSERT OR IGNORE INTO drives VALUES (?, ?, ?, ?)",
                (record.id, json.dumps(record.config), record.created_at, record.updated_at),
            )
            if cur.rowcount != 1:
                return False
            for table in _TABLES:  # leftovers of a deleted drive
                c.execute(f"DELETE FROM {table} WHERE drive_id = ?", (record.id,))
            return True

        return self._write(fn)

    def get_drive(self, drive_id: str) -> DriveRecord | None:
        row = self._reader().execute("SELECT * FROM drives WHERE id = ?", (drive_id,)).fetchone()
        return None if row is None else DriveRecord(row[0], json.loads(row[1]), row[2], row[3])

    def list_drives(self) -> list[DriveRecord]:
        rows = self._reader().execute("SELECT * FROM drives ORDER BY id").fetchall()
        return [DriveRecord(r[0], json.loads(r[1]), r[2], r[3]) for r in rows]

    def update_drive(self, record: DriveRecord) -> None:
        self._write(
            lambda c: c.execute(
                "UPDATE drives SET config = ?, updated_at = ? WHERE id = ?",
                (json.dumps(record.config), record.updated_at, record.id),
            )
        )

    def delete_drive(self, drive_id: str) -> bool:
        def fn(c: sqlite3.Connection) -> bool:
            for table in _TABLES:
                c.execute(f"DELETE FROM {table} WHERE drive_id = ?", (drive_id,))
            return c.execute("DELETE FROM drives WHERE id = ?", (drive_id,)).rowcount == 1

        return self._write(fn)

    # -- batches -----------------------------------------------------------------------
    def commit_batch(
        self,
        drive_id: str,
        seq: int,
        rows: list[HistoryRow],
        checkpoint: dict[str, Any],
        alarms: list[AlarmUpdate] | None = None,
        samples: int = 0,
        events: list[DataEvent] | None = None,
    ) -> None:
        data = [
            (drive_id, r.t, r.temperature_c, r.rise_k, r.speed_rad_s, r.current_rms_a,
             int(r.observable))
            for r in rows
        ]  # fmt: skip
        snap = json.dumps(checkpoint)

        def fn(c: sqlite3.Connection) -> None:
            c.executemany("INSERT OR REPLACE INTO history VALUES (?, ?, ?, ?, ?, ?, ?)", data)
            if rows:  # the rollup blocks this batch touched, recomputed whole (exact on replace)
                lo = math.floor(rows[0].t / ROLLUP_S) * ROLLUP_S
                hi = (math.floor(rows[-1].t / ROLLUP_S) + 1) * ROLLUP_S
                c.execute(_ROLLUP_FROM_HISTORY, (drive_id, lo, hi))
            c.execute(
                "INSERT INTO checkpoints (drive_id, seq, snapshot, batches, samples)"
                " VALUES (?, ?, ?, 1, ?) ON CONFLICT (drive_id) DO UPDATE SET seq = excluded.seq,"
                " snapshot = excluded.snapshot, batches = batches + 1,"
                " samples = samples + excluded.samples",
                (drive_id, seq, snap, samples),
            )
            for a in alarms or ():
                _apply_alarm(c, drive_id, a)
            c.executemany("INSERT INTO events (drive_id, t, kind, detail) VALUES (?, ?, ?, ?)",
                          [(drive_id, e.t, e.kind, json.dumps(e.detail))
                           for e in events or ()])  # fmt: skip

        self._write(fn)

    def alarms(self, active: bool | None = None, drive_id: str | None = None) -> list[AlarmRecord]:
        where: list[str] = []
        args: list[Any] = []
        if active is not None:
            where.append("cleared_at IS NULL" if active else "cleared_at IS NOT NULL")
        if drive_id is not None:
            where.append("drive_id = ?")
            args.append(drive_id)
        sql = f"SELECT {_ALARM_COLS} FROM alarms"
        if where:
            sql += " WHERE " + " AND ".join(where)
        rows = self._reader().execute(sql + " ORDER BY id", args).fetchall()
        return [AlarmRecord(*r) for r in rows]

    def ack_alarm(self, alarm_id: int, by: str, at: float) -> AlarmRecord | None:
        def fn(c: sqlite3.Connection) -> AlarmRecord | None:
            c.execute("UPDATE alarms SET acked_by = ?, acked_at = ? WHERE id = ?",
                      (by, at, alarm_id))  # fmt: skip
            row = c.execute(f"SELECT {_ALARM_COLS} FROM alarms WHERE id = ?",
                            (alarm_id,)).fetchone()  # fmt: skip
            return None if row is None else AlarmRecord(*row)

        return self._write(fn)

    def ingest_stats(self, drive_id: str) -> IngestStats | None:
        row = (
            self._reader()
            .execute(
                "SELECT seq, batches, samples FROM checkpoints WHERE drive_id = ?", (drive_id,)
            )  # fmt: skip
            .fetchone()
        )
        return None if row is None else IngestStats(int(row[0]), int(row[1]), int(row[2]))

    def events(self, drive_id: str, start: float, end: float) -> list[DataEvent]:
        rows = self._reader().execute(
            "SELECT t, kind, detail FROM events WHERE drive_id = ? AND t >= ? AND t <= ?"
            " ORDER BY t, id", (drive_id, start, end)).fetchall()  # fmt: skip
        return [DataEvent(r[0], r[1], json.loads(r[2])) for r in rows]

    def checkpoint(self, drive_id: str) -> tuple[int, dict[str, Any]] | None:
        row = (
            self._reader()
            .execute("SELECT seq, snapshot FROM checkpoints WHERE drive_id = ?", (drive_id,))
            .fetchone()
        )
        return None if row is None else (int(row[0]), json.loads(row[1]))

    def history_buckets(
        self, drive_id: str, start: float, end: float, max_points: int
    ) -> dict[str, list[Any]]:
        """Rows in ``[start, end]`` aggregated in SQL into at most ``max_points`` buckets.

        Buckets of ``ROLLUP_MIN_BUCKET_S`` or wider come from the 10 s rollup: a block
        counts whole in the bucket holding its start (or the first, if it starts before
        ``start``), so the outer edges widen by less than one block.
        """
        width = (end - start) / max_points
        if width >= ROLLUP_MIN_BUCKET_S:
            edge = f"MAX(b * {ROLLUP_S!r}, ?)"
            aggs = ", ".join(f"SUM({f}_sum) / SUM(n), MIN({f}_min), MAX({f}_max)"
                             for f in HISTORY_FIELDS)  # fmt: skip
            sql = (
                f"SELECT MIN(CAST(({edge} - ?) / ? AS INTEGER), ?) AS k, MAX(t_last), SUM(n),"
                f" {aggs}, CAST(SUM(observable_sum) AS REAL) / SUM(n) FROM history_rollup"
                " WHERE drive_id = ? AND b >= ? AND b <= ? GROUP BY k ORDER BY k"
            )
            args: tuple[Any, ...] = (start, start, width, max_points - 1, drive_id,
                                     math.floor(start / ROLLUP_S),
                                     math.floor(end / ROLLUP_S))  # fmt: skip
        else:
            aggs = ", ".join(f"AVG({f}), MIN({f}), MAX({f})" for f in HISTORY_FIELDS)
            sql = (
                f"SELECT MIN(CAST((t - ?) / ? AS INTEGER), ?) AS k, MAX(t), COUNT(*), {aggs},"
                " AVG(observable) FROM history WHERE drive_id = ? AND t >= ? AND t <= ?"
                " GROUP BY k ORDER BY k"
            )
            args = (start, width, max_points - 1, drive_id, start, end)
        rows = self._reader().execute(sql, args).fetchall()
        out: dict[str, list[Any]] = {"t": [r[1] for r in rows], "n": [r[2] for r in rows]}
        for k, f in enumerate(HISTORY_FIELDS):
            for j, stat in enumerate(("mean", "min", "max")):
                out[f"{f}_{stat}"] = [r[3 + 3 * k + j] for r in rows]
        out["observable_fraction"] = [r[-1] for r in rows]
        return out

    # -- tokens ------------------------------------------------------------------------
    def create_token(self, record: TokenRecord) -> None:
        r = record
        self._write(lambda c: c.execute(
            f"INSERT INTO tokens ({_TOKEN_COLS}) VALUES (?, ?, ?, ?, ?, ?, ?)",
            (r.id, r.digest, r.role, json.dumps(list(r.drives)), r.label, r.created_at,
             r.revoked_at)))  # fmt: skip

    def token_by_digest(self, digest: str) -> TokenRecord | None:
        row = (
            self._reader()
            .execute(f"SELECT {_TOKEN_COLS} FROM tokens WHERE digest = ?", (digest,))
            .fetchone()
        )
        return None if row is None else _token(row)

    def list_tokens(self) -> list[TokenRecord]:
        rows = self._reader().execute(f"SELECT {_TOKEN_COLS} FROM tokens ORDER BY created_at")
        return [_token(r) for r in rows.fetchall()]

    def revoke_token(self, token_id: str, at: float) -> bool:
        return self._write(lambda c: c.execute(
            "UPDATE tokens SET revoked_at = ? WHERE id = ? AND revoked_at IS NULL",
            (at, token_id)).rowcount == 1)  # fmt: skip

    def history(self, drive_id: str, start: float, end: float) -> list[HistoryRow]:
        rows = (
            self._reader()
            .execute(
                "SELECT t, temperature_c, rise_k, speed_rad_s, current_rms_a, observable"
                " FROM history WHERE drive_id = ? AND t >= ? AND t <= ? ORDER BY t",
                (drive_id, start, end),
            )
            .fetchall()
        )
        return [HistoryRow(r[0], r[1], r[2], r[3], r[4], bool(r[5])) for r in rows]


_TOKEN_COLS = "id, digest, role, drives, label, created_at, revoked_at"


def _token(row: tuple[Any, ...]) -> TokenRecord:
    return TokenRecord(row[0], row[1], row[2], tuple(json.loads(row[3])), row[4], row[5], row[6])


def _migrate(c: sqlite3.Connection) -> None:
    """Bring an older file's schema up to date (``PRAGMA user_version``)."""
    (version,) = c.execute("PRAGMA user_version").fetchone()
    if version < 1:  # 1: the history rollup, filled from the history already stored
        c.execute("BEGIN IMMEDIATE")
        c.execute("DELETE FROM history_rollup")
        for (drive_id,) in c.execute("SELECT DISTINCT drive_id FROM history").fetchall():
            c.execute(_ROLLUP_FROM_HISTORY, (drive_id, 0.0, float("inf")))
        c.execute("PRAGMA user_version = 1")
        c.execute("COMMIT")
        version = 1
    if version < 2:  # 2: ingest counters on the checkpoint (the events table is new)
        cols = {r[1] for r in c.execute("PRAGMA table_info(checkpoints)").fetchall()}
        c.execute("BEGIN IMMEDIATE")
        for col in ("batches", "samples"):
            if col not in cols:
                c.execute(f"ALTER TABLE checkpoints ADD COLUMN {col} INTEGER NOT NULL DEFAULT 0")
        c.execute("PRAGMA user_version = 2")
        c.execute("COMMIT")


def _apply_alarm(c: sqlite3.Connection, drive_id: str, a: AlarmUpdate) -> None:
    """One active alarm per drive and kind: raised, escalated or eased, and cleared."""
    active = c.execute(
        "SELECT id FROM alarms WHERE drive_id = ? AND kind = ? AND cleared_at IS NULL",
        (drive_id, a.kind),
    ).fetchone()
    if a.level == "ok":
        if active is not None:
            c.execute("UPDATE alarms SET cleared_at = ? WHERE id = ?", (a.t, active[0]))
    elif active is None:
        c.execute(
            "INSERT INTO alarms (drive_id, kind, level, value, threshold, raised_at)"
            " VALUES (?, ?, ?, ?, ?, ?)",
            (drive_id, a.kind, a.level, a.value, a.threshold, a.t),
        )
    else:
        c.execute("UPDATE alarms SET level = ?, value = ?, threshold = ? WHERE id = ?",
                  (a.level, a.value, a.threshold, active[0]))  # fmt: skip
