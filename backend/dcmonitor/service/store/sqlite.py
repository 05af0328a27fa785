"""SQLite, the embedded default: one file, WAL, ``synchronous=NORMAL`` (a committed
transaction survives a crash of the process)."""

from __future__ import annotations

import fcntl
import os
import sqlite3
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dcmonitor.service.store import webhooks
from dcmonitor.service.store.base import WriteFuture
from dcmonitor.service.store.sql import Conn, Dialect, SqlStore, log

SQLITE = Dialect("sqlite", (sqlite3.Error,), begin="BEGIN IMMEDIATE", least="MIN",
                 greatest="MAX", double="REAL")  # fmt: skip
SCHEMA_VERSION = 6
_SCHEMA = """
CREATE TABLE IF NOT EXISTS drives (
    id TEXT PRIMARY KEY, config TEXT NOT NULL, created_at REAL NOT NULL, updated_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS history (
    drive_id TEXT NOT NULL, t REAL NOT NULL, temperature_c REAL NOT NULL, rise_k REAL NOT NULL,
    speed_rad_s REAL NOT NULL, current_rms_a REAL NOT NULL, observable INTEGER NOT NULL,
    temperature_sd_k REAL, implausible_fraction REAL,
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
    temperature_var_sum REAL NOT NULL DEFAULT 0, temperature_var_n INTEGER NOT NULL DEFAULT 0,
    implausible_sum REAL NOT NULL DEFAULT 0, implausible_n INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (drive_id, b)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS partitions (
    p INTEGER PRIMARY KEY, stream_seq INTEGER NOT NULL DEFAULT 0, owner TEXT NOT NULL DEFAULT '',
    epoch INTEGER NOT NULL DEFAULT 0, stream_id TEXT NOT NULL DEFAULT ''
);
""" + webhooks.schema("REAL", "INTEGER PRIMARY KEY AUTOINCREMENT")  # 5: webhooks
#: Columns added to tables of an older file, and the schema version that brought them:
#: 2 the ingest counters, 3 the temperature's standard deviation (NULL in older rows) and
#: its rollup (older blocks have no rows with one: 0 and 0), 4 the fraction of samples
#: flagged implausible and its rollup (likewise), 6 the identity of the stream a scale-out
#: partition's position belongs to.
_ADDED_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("checkpoints", "batches", "INTEGER NOT NULL DEFAULT 0"),
    ("checkpoints", "samples", "INTEGER NOT NULL DEFAULT 0"),
    ("history", "temperature_sd_k", "REAL"),
    ("history_rollup", "temperature_var_sum", "REAL NOT NULL DEFAULT 0"),
    ("history_rollup", "temperature_var_n", "INTEGER NOT NULL DEFAULT 0"),
    ("history", "implausible_fraction", "REAL"),
    ("history_rollup", "implausible_sum", "REAL NOT NULL DEFAULT 0"),
    ("history_rollup", "implausible_n", "INTEGER NOT NULL DEFAULT 0"),
    ("partitions", "stream_id", "TEXT NOT NULL DEFAULT ''"),
)


#: How long a writer waits for its turn before it commits under SQLite's lock alone, s.
TURN_WAIT_S = 5.0
#: How often the writer thread checkpoints the write-ahead log into the database file
#: while there are writes, s (:meth:`SqliteStore._maintain`).
CHECKPOINT_S = 0.5
#: The log's size at which a committing connection checkpoints it itself, pages of 4 kB:
#: a safety net the writer thread's checkpoints keep the log below.
AUTOCHECKPOINT_PAGES = 16384


def writers_lock_path(db: Path) -> str:
    """The lock file beside the database file that its writers take turns by."""
    return f"{db}-writer"


class SqliteStore(SqlStore):
    dialect = SQLITE
    inline_writes = True
    maintain_every_s = CHECKPOINT_S

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._path = path
        self._written, self._checkpointed = False, time.monotonic()
        # The writers' turn, beside the file (_take_turn): before the writer starts.
        self._turn = os.open(writers_lock_path(path), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            super().__init__()
        except BaseException:
            os.close(self._turn)
            raise

    def _run_in_turn(self, group: Sequence[tuple[Callable[[Conn], Any], WriteFuture]],
                     block: bool) -> bool:  # fmt: skip
        """One transaction for the group in the writers' turn (:meth:`_take_turn`), or,
        without ``block``, False if another process has the turn."""
        turn = self._take_turn() if block else self._try_turn()
        if not (block or turn):
            return False
        try:
            self._run_group(group)
        finally:
            if turn:
                fcntl.flock(self._turn, fcntl.LOCK_UN)
        self._written = True
        return True

    def _maintain(self) -> None:
        """Every ``CHECKPOINT_S`` after writes: the log checkpointed into the database, in
        the writers' turn. SQLite would do it in the connection whose commit fills the
        log to 1000 pages, which here is the event loop: it stopped for 10-40 ms each time,
        about twice a second under wrk. In the turn no other writer appends meanwhile, so
        the checkpoint catches up and the next commit starts the log from its beginning;
        the event loop's commits go to this thread until it is done (:meth:`write_now`)."""
        if not self._written or time.monotonic() - self._checkpointed < CHECKPOINT_S:
            return
        if not self._try_turn():  # not waited for: the next round tries again
            return
        try:
            self._writer.execute("PRAGMA wal_checkpoint(PASSIVE)")
        except self.dialect.errors as e:  # the next one tries again; the log holds it all
            log.warning("sqlite: checkpoint of the write-ahead log failed: %s", e)
        finally:
            fcntl.flock(self._turn, fcntl.LOCK_UN)
        self._written, self._checkpointed = False, time.monotonic()

    def _take_turn(self) -> bool:
        """The writers' turn: the processes of a sharded service (and any other store on
        the file) take it by ``flock`` on the lock file before they begin a transaction, and
        one that finds it taken looks again after 50 us, doubling to 1 ms. Left to SQLite's
        own lock, a writer that found the file locked slept in the busy handler for 1, 2,
        5, 10 ms... between tries, with its event loop stopped. Under wrk on two processes,
        in turns: 1.90 M samples/s on average against 1.81 M without the turn (run by run
        -9 % to +26 %; this machine's speed drifts). A turn held for ``TURN_WAIT_S`` (a
        stopped process) is not waited for longer: the commit goes on under SQLite's lock
        alone, and its busy timeout. False then. Only the writer thread waits here: the
        event loop's commits (:meth:`write_now` without ``block``) find the turn taken at
        once and leave their group to the thread."""
        pause, deadline = 50e-6, 0.0
        while not self._try_turn():
            now = time.monotonic()
            deadline = deadline or now + TURN_WAIT_S
            if now >= deadline:
                return False
            time.sleep(pause)
            pause = min(2.0 * pause, 1e-3)
        return True

    def _try_turn(self) -> bool:
        """The writers' turn if it is free, else False at once."""
        try:
            fcntl.flock(self._turn, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True

    def close(self) -> None:
        super().close()
        os.close(self._turn)

    def _connect(self) -> Conn:
        conn = sqlite3.connect(self._path, check_same_thread=False, isolation_level=None)
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable across process crashes
        conn.execute("PRAGMA busy_timeout=5000")
        conn.execute(f"PRAGMA wal_autocheckpoint={AUTOCHECKPOINT_PAGES}")
        return conn

    def _prepare(self, c: Conn) -> None:
        """Create the tables, and bring an older file up to date (``PRAGMA user_version``)."""
        assert isinstance(c, sqlite3.Connection)
        c.executescript(_SCHEMA)
        (version,) = c.execute("PRAGMA user_version").fetchone()
        if version >= SCHEMA_VERSION:
            return
        # One transaction, under the write lock: another process opening the file at the
        # same time (`dcmonitor token`) waits, then finds it done.
        c.execute("BEGIN IMMEDIATE")
        (version,) = c.execute("PRAGMA user_version").fetchone()
        # Columns first: the rollup below is built from the history's present columns.
        for table, column, decl in _ADDED_COLUMNS:
            present = {r[1] for r in c.execute(f"PRAGMA table_info({table})").fetchall()}
            if column not in present:
                c.execute(f"ALTER TABLE {table} ADD COLUMN {column} {decl}")
        if version < 1:  # 1: the history rollup, filled from the history already stored
            self.rollup_all(c)
        c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        c.execute("COMMIT")
