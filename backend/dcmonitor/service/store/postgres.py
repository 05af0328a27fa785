"""PostgreSQL (psycopg 3), for plants that run one: the same statements as SQLite's.

The database URL is libpq's (``postgresql://user@host:5432/db``); a schema other
than ``public`` can be chosen with ``?options=-csearch_path%3Dname``. History
is keyed by (drive, time), which is the order every history query reads in.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import psycopg
import psycopg.errors

from dcmonitor.service.store import webhooks
from dcmonitor.service.store.base import StoreError
from dcmonitor.service.store.sql import Conn, Dialect, SqlStore

POSTGRES = Dialect("postgresql", (psycopg.Error,), begin="BEGIN", least="LEAST",
                   greatest="GREATEST", double="DOUBLE PRECISION",
                   share_drives="SELECT pg_advisory_xact_lock_shared(724652,"
                   " hashtext(id)) FROM unnest(?::text[]) AS u(id) ORDER BY id",
                   lock_drive="SELECT pg_advisory_xact_lock(724652, hashtext(?))")  # fmt: skip
SCHEMA_VERSION = 7
MIGRATION_TRIES = 5
_F = "DOUBLE PRECISION"
_SCHEMA = (
    f"""
CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS drives (
    id TEXT PRIMARY KEY, config TEXT NOT NULL, created_at {_F} NOT NULL, updated_at {_F} NOT NULL
);
CREATE TABLE IF NOT EXISTS history (
    drive_id TEXT NOT NULL, t {_F} NOT NULL, temperature_c {_F} NOT NULL, rise_k {_F} NOT NULL,
    speed_rad_s {_F} NOT NULL, current_rms_a {_F} NOT NULL, observable INTEGER NOT NULL,
    temperature_sd_k {_F}, implausible_fraction {_F},
    PRIMARY KEY (drive_id, t)
);
CREATE TABLE IF NOT EXISTS checkpoints (
    drive_id TEXT PRIMARY KEY, seq BIGINT NOT NULL, snapshot TEXT NOT NULL,
    batches BIGINT NOT NULL DEFAULT 0, samples BIGINT NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS events (
    id BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY, drive_id TEXT NOT NULL,
    t {_F} NOT NULL, kind TEXT NOT NULL, detail TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS events_drive_t ON events (drive_id, t);
CREATE TABLE IF NOT EXISTS alarms (
    id BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY, drive_id TEXT NOT NULL,
    kind TEXT NOT NULL, level TEXT NOT NULL, value {_F} NOT NULL, threshold {_F} NOT NULL,
    raised_at {_F} NOT NULL, cleared_at {_F}, acked_by TEXT, acked_at {_F}
);
CREATE INDEX IF NOT EXISTS alarms_active ON alarms (cleared_at, drive_id);
CREATE TABLE IF NOT EXISTS tokens (
    id TEXT PRIMARY KEY, digest TEXT NOT NULL UNIQUE, role TEXT NOT NULL, drives TEXT NOT NULL,
    label TEXT NOT NULL, created_at {_F} NOT NULL, revoked_at {_F}
);
CREATE TABLE IF NOT EXISTS history_rollup (
    drive_id TEXT NOT NULL, b BIGINT NOT NULL, t_last {_F} NOT NULL, n BIGINT NOT NULL,
    temperature_c_sum {_F}, temperature_c_min {_F}, temperature_c_max {_F},
    rise_k_sum {_F}, rise_k_min {_F}, rise_k_max {_F},
    speed_rad_s_sum {_F}, speed_rad_s_min {_F}, speed_rad_s_max {_F},
    current_rms_a_sum {_F}, current_rms_a_min {_F}, current_rms_a_max {_F},
    observable_sum BIGINT NOT NULL,
    temperature_var_sum {_F} NOT NULL DEFAULT 0, temperature_var_n BIGINT NOT NULL DEFAULT 0,
    implausible_sum {_F} NOT NULL DEFAULT 0, implausible_n BIGINT NOT NULL DEFAULT 0,
    PRIMARY KEY (drive_id, b)
);
-- Schema 5: where each stream partition's worker is (scale-out mode, see service/jetstream).
CREATE TABLE IF NOT EXISTS partitions (
    p INTEGER PRIMARY KEY, stream_seq BIGINT NOT NULL DEFAULT 0, owner TEXT NOT NULL DEFAULT '',
    epoch BIGINT NOT NULL DEFAULT 0, stream_id TEXT NOT NULL DEFAULT ''
);
-- Schema 3 on a database of an older version: the temperature's standard deviation (NULL
-- in older rows) and its rollup (older blocks have no rows with one: 0 and 0).
ALTER TABLE history ADD COLUMN IF NOT EXISTS temperature_sd_k {_F};
ALTER TABLE history_rollup ADD COLUMN IF NOT EXISTS temperature_var_sum {_F} NOT NULL DEFAULT 0;
ALTER TABLE history_rollup ADD COLUMN IF NOT EXISTS temperature_var_n BIGINT NOT NULL DEFAULT 0;
-- Schema 4: the fraction of samples flagged implausible (NULL in older rows) and its rollup.
ALTER TABLE history ADD COLUMN IF NOT EXISTS implausible_fraction {_F};
ALTER TABLE history_rollup ADD COLUMN IF NOT EXISTS implausible_sum {_F} NOT NULL DEFAULT 0;
ALTER TABLE history_rollup ADD COLUMN IF NOT EXISTS implausible_n BIGINT NOT NULL DEFAULT 0;
"""
    + webhooks.schema(_F, "BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY")  # 6: webhooks
    + """;
-- Schema 7: the identity of the stream a partition's position and epoch belong to. Last:
-- the writers of older versions lock the partitions after the history tables, and an
-- ALTER TABLE here before theirs deadlocked with them.
ALTER TABLE partitions ADD COLUMN IF NOT EXISTS stream_id TEXT NOT NULL DEFAULT ''
"""
)


class _PgConn:
    """psycopg's connection with the store's ``?`` parameters and sqlite3's small API."""

    def __init__(self, raw: psycopg.Connection[Any]) -> None:
        self.raw = raw

    def execute(self, sql: str, args: Sequence[Any] = ()) -> Any:
        return self.raw.execute(sql.replace("?", "%s"), args)

    def executemany(self, sql: str, rows: Sequence[Sequence[Any]]) -> Any:
        cur = self.raw.cursor()
        cur.executemany(sql.replace("?", "%s"), rows)
        return cur

    def close(self) -> None:
        self.raw.close()


class PostgresStore(SqlStore):
    dialect = POSTGRES

    def __init__(self, url: str) -> None:
        self._url = url
        try:
            super().__init__()
        except psycopg.Error as e:
            raise StoreError(f"postgresql: {e}".strip()) from e

    def _connect(self) -> Conn:
        return _PgConn(psycopg.connect(self._url, autocommit=True, connect_timeout=10,
                                       application_name="dcmonitor"))  # fmt: skip

    def _prepare(self, c: Conn) -> None:
        """Create or migrate the schema. A migration's ALTER TABLE may deadlock with the
        writes of the processes of an older version still running (PostgreSQL then aborts
        one of the two): it is tried again, up to ``MIGRATION_TRIES`` times."""
        for attempt in range(MIGRATION_TRIES):
            try:
                self._migrate(c)
                return
            except psycopg.errors.DeadlockDetected:
                c.execute("ROLLBACK")
                if attempt == MIGRATION_TRIES - 1:
                    raise
                time.sleep(0.2 * (attempt + 1))

    def _migrate(self, c: Conn) -> None:
        c.execute("BEGIN")
        c.execute("SELECT pg_advisory_xact_lock(724651)")  # two services starting at once
        if c.execute("SELECT to_regclass('schema_version')").fetchone()[0] is not None:
            row = c.execute("SELECT version FROM schema_version").fetchone()
            if row is not None and row[0] >= SCHEMA_VERSION:
                # Up to date: no DDL, whose table locks would deadlock with the writes of
                # the nodes and workers already running on this database.
                c.execute("COMMIT")
                return
        for statement in _SCHEMA.split(";"):
            if statement.strip():
                c.execute(statement)
        row = c.execute("SELECT version FROM schema_version").fetchone()
        if row is None:
            c.execute("INSERT INTO schema_version VALUES (?)", (SCHEMA_VERSION,))
        elif row[0] < SCHEMA_VERSION:
            c.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION,))
        c.execute("COMMIT")
