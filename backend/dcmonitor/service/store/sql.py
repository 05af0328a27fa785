"""The SQL store shared by SQLite and PostgreSQL: one writer thread with group commits.

Every write goes through the writer thread; a caller waits until the
transaction holding its write has committed, so an acknowledgement means the
data is on disk. Writes that arrive together share one commit. Readers use a
connection per thread. The statements are written once, with ``?`` parameters;
a :class:`Dialect` supplies the few expressions the two engines spell apart.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import queue
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, InvalidStateError
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np

from dcmonitor.service.store import codec, webhooks
from dcmonitor.service.store.base import (
    CALIBRATION_EVENT_KINDS,
    AlarmRecord,
    AlarmUpdate,
    DataEvent,
    DriveRecord,
    Fenced,
    HistoryRow,
    IngestStats,
    StoreError,
    StreamPosition,
    TokenRecord,
    WriteFuture,
)

T = TypeVar("T")
_ALARM_COLS = (
    "id, drive_id, kind, level, value, threshold, raised_at, cleared_at, acked_by, acked_at"
)
_MAX_GROUP = 256  # writes per commit at most
HISTORY_FIELDS = ("temperature_c", "rise_k", "speed_rad_s", "current_rms_a")
log = logging.getLogger("dcmonitor.store")
_TABLES = ("history", "history_rollup", "checkpoints", "alarms", "events")  # rows keyed by drive_id
#: Block of the history rollup, s: block b holds the rows with ``b*ROLLUP_S <= t < (b+1)*ROLLUP_S``.
ROLLUP_S = 10.0
KEPT_KINDS = ", ".join(f"'{k}'" for k in CALIBRATION_EVENT_KINDS)  # never aged out
#: Buckets at least this wide (s) are served from the rollup, their edges rounded to its blocks.
ROLLUP_MIN_BUCKET_S = 4 * ROLLUP_S
# The temperature's standard deviation (K) is rolled up as the sum of its squares over the
# rows that have one, and their count (rows stored by older versions have none): a bucket
# reports the RMS of its rows' standard deviations, the square root of their mean variance.
# The flagged fraction likewise: its sum over the rows that have one, and their count.
_ROLLUP_COLS = ["t_last", "n"] + [f"{f}_{s}" for f in HISTORY_FIELDS
                                   for s in ("sum", "min", "max")] + [
    "observable_sum", "temperature_var_sum", "temperature_var_n", "implausible_sum",
    "implausible_n"]  # fmt: skip
_HISTORY_COLS = ["temperature_c", "rise_k", "speed_rad_s", "current_rms_a", "observable",
                 "temperature_sd_k", "implausible_fraction"]  # fmt: skip
# Columns named, not positional: an upgraded table has its added columns at the end.
_INSERT_EVENT = "INSERT INTO events (drive_id, t, kind, detail) VALUES (?, ?, ?, ?)"
_UPSERT_CHECKPOINT = (
    "INSERT INTO checkpoints (drive_id, seq, snapshot, batches, samples)"
    " VALUES (?, ?, ?, 1, ?) ON CONFLICT (drive_id) DO UPDATE SET seq = excluded.seq,"
    " snapshot = excluded.snapshot, batches = checkpoints.batches + 1,"
    " samples = checkpoints.samples + excluded.samples"
    # A retry after a commit whose outcome was unknown is not counted twice.
    " WHERE checkpoints.seq < excluded.seq"
)
_INSERT_HISTORY = (
    f"INSERT INTO history (drive_id, t, {', '.join(_HISTORY_COLS)})"
    f" VALUES ({', '.join('?' * (len(_HISTORY_COLS) + 2))})"
    " ON CONFLICT (drive_id, t) DO UPDATE SET "
    + ", ".join(f"{k} = excluded.{k}" for k in _HISTORY_COLS)
)


class Conn(Protocol):
    """What the store needs of a DB-API connection (sqlite3's, or psycopg's adapted)."""

    def execute(self, sql: str, args: Sequence[Any] = ...) -> Any: ...
    def executemany(self, sql: str, rows: Sequence[Sequence[Any]]) -> Any: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class Dialect:
    name: str
    errors: tuple[type[Exception], ...]  # the driver's errors: a failed commit is a StoreError
    begin: str  # opens the writer's transaction
    least: str  # scalar minimum of two values
    greatest: str  # scalar maximum of two values
    double: str  # the 64-bit float type, for casts
    #: A batch's transaction takes these shared locks of its drives (one parameter:
    #: the ids), and a delete of a drive the exclusive one (its id), so that the delete
    #: waits for the commits under way for it. PostgreSQL's advisory locks (in memory:
    #: a row lock would be written to the drive's row in every commit); "" for SQLite,
    #: whose transactions are serial already.
    share_drives: str = ""
    lock_drive: str = ""

    def floor_int(self, expr: str) -> str:
        """``expr`` (>= 0 where used) down to an integer."""
        if self.name == "sqlite":
            return f"CAST({expr} AS INTEGER)"  # truncates, which is floor for >= 0
        return f"CAST(floor({expr}) AS BIGINT)"  # PostgreSQL's CAST rounds


_MAX_IDLE = 8  # idle reader connections kept


def _close_quietly(conn: Conn, errors: tuple[type[Exception], ...]) -> None:
    try:
        conn.close()
    except errors:
        pass


class _Rows:
    """``execute(sql, args).fetchone()/.fetchall()`` over the store's pooled reads."""

    def __init__(self, read: Callable[[str, Sequence[Any]], list[Any]]) -> None:
        self._read = read
        self._rows: list[Any] = []

    def execute(self, sql: str, args: Sequence[Any] = ()) -> _Rows:
        out = _Rows(self._read)
        out._rows = self._read(sql, args)
        return out

    def fetchone(self) -> Any:
        return self._rows[0] if self._rows else None

    def fetchall(self) -> list[Any]:
        return self._rows


class SqlStore(webhooks.WebhookStore):
    """The store's logic; a subclass opens the connections and owns the schema."""

    dialect: Dialect
    #: Whether a write is cheaper on the caller's thread than a hop to the writer thread
    #: (an embedded database: a commit is a few hundred microseconds of CPU, no network).
    inline_writes = False

    def __init__(self) -> None:
        d = self.dialect
        block = d.floor_int(f"t / {ROLLUP_S!r}")
        self._rollup_sql = (
            f"INSERT INTO history_rollup (drive_id, b, {', '.join(_ROLLUP_COLS)})"
            f" SELECT drive_id, {block} AS b, MAX(t), COUNT(*), "
            + ", ".join(f"SUM({f}), MIN({f}), MAX({f})" for f in HISTORY_FIELDS)
            + ", SUM(observable), COALESCE(SUM(temperature_sd_k * temperature_sd_k), 0),"
            " COUNT(temperature_sd_k), COALESCE(SUM(implausible_fraction), 0),"
            " COUNT(implausible_fraction) FROM history WHERE drive_id = ? AND t >= ? AND t < ?"
            " GROUP BY drive_id, b ON CONFLICT (drive_id, b) DO UPDATE SET "
            + ", ".join(f"{c} = excluded.{c}" for c in _ROLLUP_COLS)
        )
        self._writer = self._connect()
        self._prepare(self._writer)
        self._wlock = threading.Lock()  # the writer connection: its thread, or write_now
        self._idle: queue.Queue[Conn] = queue.Queue()
        # Groups of writes (a submit's one, or a loop's group the store was busy for).
        self._queue: queue.Queue[list[tuple[Callable[[Conn], Any], Future[Any]]] | None]
        self._queue = queue.Queue()
        self._closing, self._closed = threading.Lock(), False
        self._thread = threading.Thread(target=self._write_loop, name=f"{d.name}-writer",
                                        daemon=True)  # fmt: skip
        self._thread.start()

    def _connect(self) -> Conn:
        """A new connection in autocommit mode (the writer opens its own transactions)."""
        raise NotImplementedError

    def _prepare(self, c: Conn) -> None:
        """Create or migrate the schema, on the writer's connection before it starts."""
        raise NotImplementedError

    def rollup_all(self, c: Conn) -> None:
        """Rebuild the whole rollup from the history (a schema migration's step)."""
        c.execute("DELETE FROM history_rollup")
        for (drive_id,) in c.execute("SELECT DISTINCT drive_id FROM history").fetchall():
            c.execute(self._rollup_sql, (drive_id, 0.0, float("inf")))

    # -- writer ------------------------------------------------------------------------
    #: How often the writer thread does its :meth:`_maintain` work, s (None: never).
    maintain_every_s: float | None = None

    def _write_loop(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=self.maintain_every_s)
            except queue.Empty:
                self._maintain_safely()
                continue
            if item is None:
                return
            group = list(item)
            while len(group) < _MAX_GROUP:
                try:
                    nxt = self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._queue.put(None)
                    break
                group += nxt
            try:
                with self._wlock:
                    self._run_in_turn(group, block=True)
            except Exception as e:  # noqa: BLE001 (the thread must live on for the others)
                log.exception(
                    "%s writer: a group failed outside its transaction", self.dialect.name
                )
                for _, fut in group:
                    _settle(fut, None, StoreError(f"{self.dialect.name} write failed: {e}"))
            self._maintain_safely()

    def _maintain_safely(self) -> None:
        try:
            with self._wlock:
                self._maintain()
        except Exception:  # noqa: BLE001 (tried again next time)
            log.exception("%s writer: maintenance failed", self.dialect.name)

    def _maintain(self) -> None:
        """Work the writer thread does besides the writes, holding ``_wlock``: nothing
        here (SQLite's store checkpoints its log)."""

    def _run_in_turn(self, group: Sequence[tuple[Callable[[Conn], Any], WriteFuture]],
                     block: bool) -> bool:  # fmt: skip
        """:meth:`_run_group` in the writers' turn, where the store has one (SQLite's
        processes take turns); without ``block``, False at once if another writer has it
        (nothing written). The caller holds ``_wlock``."""
        self._run_group(group)
        return True

    def _run_group(self, group: Sequence[tuple[Callable[[Conn], Any], WriteFuture]]) -> None:
        """One transaction for the ``group``, each future given its write's outcome; the
        caller holds ``_wlock``. Batches go together, a statement per table; if one of them
        fails, each write goes on its own (one bad write must not sink the group)."""
        results: list[tuple[WriteFuture, Any, BaseException | None]] = []
        batches = [(fn, fut) for fn, fut in group if isinstance(fn, _BatchWrite)]
        others = [(fn, fut) for fn, fut in group if not isinstance(fn, _BatchWrite)]
        try:
            self._writer.execute(self.dialect.begin)
            if batches:
                self._writer.execute("SAVEPOINT b")
                try:
                    _BatchWrite.write_all(self._writer, [fn for fn, _ in batches])
                    self._writer.execute("RELEASE b")
                    results += [(fut, None, None) for _, fut in batches]
                except Exception:  # one of them is bad: each on its own, as the rest
                    self._writer.execute("ROLLBACK TO b")
                    self._writer.execute("RELEASE b")
                    others = batches + others
            for fn, fut in others:
                self._writer.execute("SAVEPOINT w")
                try:
                    results.append((fut, fn(self._writer), None))
                    self._writer.execute("RELEASE w")
                except Exception as e:
                    self._writer.execute("ROLLBACK TO w")
                    self._writer.execute("RELEASE w")
                    results.append((fut, None, e))
            self._writer.execute("COMMIT")
        except self.dialect.errors as e:
            try:
                self._writer.execute("ROLLBACK")
            except self.dialect.errors:  # the connection itself is gone: a new one
                _close_quietly(self._writer, self.dialect.errors)
                try:
                    self._writer = self._connect()
                except self.dialect.errors:
                    pass  # still down: the next group tries again
            for _, fut in group:
                _settle(fut, None, StoreError(f"{self.dialect.name} write failed: {e}"))
            return
        for fut, value, err in results:
            if isinstance(err, self.dialect.errors):  # the database's refusal: a StoreError
                err = StoreError(f"{self.dialect.name}: {err}")
            _settle(fut, value, err)

    def write_now(self, writes: Sequence[tuple[Callable[[Conn], Any], WriteFuture]],
                  block: bool = True) -> bool:  # fmt: skip
        """Commit writes (:meth:`prepare_batch`'s), each with its future, on the calling
        thread in one transaction, serialised with the writer thread: where
        ``inline_writes``, the event loop commits the batches it filtered in one turn
        itself, no thread hop in between. Without ``block``, False at once (nothing
        written) while another writer is at it: this store's writer thread, or another
        process's writer of the same file."""
        if not self._wlock.acquire(blocking=block):
            return False
        try:
            return self._run_in_turn(writes, block)
        finally:
            self._wlock.release()

    def _write(self, fn: Callable[[Conn], T]) -> T:
        return self.submit(fn).result()

    def submit(self, write: Callable[[Conn], T]) -> Future[T]:
        """Queue a write (:meth:`prepare_batch`'s) for the writer thread."""
        fut: Future[T] = Future()
        self.submit_group([(write, fut)])
        return fut

    def submit_group(self, writes: Sequence[tuple[Callable[[Conn], Any], Future[Any]]]) -> None:
        """Queue writes, each with its future, for the writer thread to commit together
        (a group :meth:`write_now` found the store busy for); after :meth:`close` they
        fail at once."""
        with self._closing:
            if not self._closed:
                self._queue.put(list(writes))
                return
        for _, fut in writes:
            _settle(fut, None, StoreError(f"{self.dialect.name}: the store is closed"))

    def _reader(self) -> _Rows:
        """Reads through a small pool of connections (made on demand, reused, at most
        ``_MAX_IDLE`` kept): worker threads come and go, connections need not."""
        return _Rows(self._read)

    def _read(self, sql: str, args: Sequence[Any]) -> list[Any]:
        errors = self.dialect.errors
        for attempt in range(2):  # a connection lost (a database restart): once more, afresh
            try:
                conn = self._idle.get_nowait()
            except queue.Empty:
                try:
                    conn = self._connect()
                except errors as e:
                    raise StoreError(f"{self.dialect.name} read failed: {e}") from e
            try:
                rows = list(conn.execute(sql, args).fetchall())
            except errors as e:
                _close_quietly(conn, errors)
                if attempt:
                    raise StoreError(f"{self.dialect.name} read failed: {e}") from e
                continue
            if self._idle.qsize() < _MAX_IDLE:
                self._idle.put(conn)
            else:
                _close_quietly(conn, errors)
            return rows
        raise AssertionError("unreachable")

    def close(self) -> None:
        with self._closing:
            self._closed = True
            self._queue.put(None)
        self._thread.join(timeout=10)
        self._writer.close()
        while not self._idle.empty():
            self._idle.get_nowait().close()

    # -- drives ------------------------------------------------------------------------
    def create_drive(self, record: DriveRecord) -> bool:
        def fn(c: Conn) -> bool:
            cur = c.execute(
                "INSERT INTO drives VALUES (?, ?, ?, ?) ON CONFLICT DO NOTHING",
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

    def update_drive(self, record: DriveRecord, events: list[DataEvent] | None = None) -> bool:
        def fn(c: Conn) -> bool:
            # Only the record it was read as: not a drive created anew under its id since.
            cur = c.execute("UPDATE drives SET config = ?, updated_at = ? WHERE id = ?"
                            " AND created_at = ?", (json.dumps(record.config),
                            record.updated_at, record.id, record.created_at))  # fmt: skip
            if cur.rowcount != 1:
                return False
            c.executemany(_INSERT_EVENT, _event_rows(record.id, events))
            return True

        return self._write(fn)

    def delete_drive(self, drive_id: str) -> bool:
        """The drive's record, then its data in a second transaction: a scale-out
        worker's commit under way for the drive finishes first (the lock) and its rows go
        with the rest, and the long delete of the data holds up no commit. Rows of a
        drive created anew under the id meanwhile are kept."""

        def drop(c: Conn) -> bool:
            if self.dialect.lock_drive:
                c.execute(self.dialect.lock_drive, (drive_id,))
            return bool(c.execute("DELETE FROM drives WHERE id = ?", (drive_id,)).rowcount == 1)

        def purge(c: Conn) -> None:
            for table in _TABLES:
                c.execute(f"DELETE FROM {table} WHERE drive_id = ? AND NOT EXISTS"
                          " (SELECT 1 FROM drives WHERE id = ?)", (drive_id, drive_id))  # fmt: skip

        gone = self._write(drop)
        self._write(purge)
        return gone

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
        self.submit(self.prepare_batch(drive_id, seq, rows, checkpoint, alarms, samples,
                                       events)).result()  # fmt: skip

    def prepare_batch(
        self,
        drive_id: str,
        seq: int,
        rows: list[HistoryRow],
        checkpoint: dict[str, Any],
        alarms: list[AlarmUpdate] | None = None,
        samples: int = 0,
        events: list[DataEvent] | None = None,
        position: StreamPosition | None = None,
        created_at: float | None = None,
    ) -> Callable[[Conn], None]:
        """:meth:`commit_batch`'s write, its rows and checkpoint encoded, for
        :meth:`write_now` (or the writer thread); ``position``: the partition's, moved in
        the same transaction; ``created_at``: the drive record's, written only if the drive
        is still that one (not deleted, nor deleted and created anew) when it commits."""
        data = [
            (drive_id, r.t, r.temperature_c, r.rise_k, r.speed_rad_s, r.current_rms_a,
             int(r.observable), r.temperature_sd_k, r.implausible_fraction)
            for r in rows
        ]  # fmt: skip
        rollup = None
        if rows:  # the rollup blocks this batch touched, recomputed whole (exact on replace)
            rollup = (drive_id, math.floor(rows[0].t / ROLLUP_S) * ROLLUP_S,
                      (math.floor(rows[-1].t / ROLLUP_S) + 1) * ROLLUP_S)  # fmt: skip
        return _BatchWrite(self._rollup_sql, drive_id, data, rollup,
                           (drive_id, seq, codec.encode(checkpoint), samples), alarms or [],
                           _event_rows(drive_id, events), position, created_at,
                           self.dialect.share_drives)  # fmt: skip

    def position_write(
        self, position: StreamPosition, drive_id: str | None = None,
        events: list[DataEvent] | None = None,
    ) -> Callable[[Conn], None]:  # fmt: skip
        rows = _event_rows(drive_id, events)

        def fn(c: Conn) -> None:
            if _move_position(c, position) and rows:  # a retry's events are in already
                c.executemany(_INSERT_EVENT, rows)

        return fn

    def claim_partition(self, p: int, owner: str, epoch: int, stream_id: str = "") -> int:
        def fn(c: Conn) -> int:
            c.execute("INSERT INTO partitions (p) VALUES (?) ON CONFLICT (p) DO NOTHING", (p,))
            if stream_id:
                # Recorded for a stream made before this one (NATS lost its files): its
                # position and epoch number another stream's messages and leases. The
                # partition starts afresh on this one. A row recorded before streams had
                # identities ('') is taken to be of this stream.
                c.execute(
                    "UPDATE partitions SET stream_seq = 0, epoch = 0, owner = ''"
                    " WHERE p = ? AND stream_id NOT IN ('', ?)",
                    (p, stream_id),
                )
                c.execute("UPDATE partitions SET stream_id = ? WHERE p = ?", (stream_id, p))
            # One statement: two claims at once cannot both win, nor an epoch go backwards.
            row = c.execute(
                "UPDATE partitions SET owner = ?, epoch = ? WHERE p = ? AND epoch < ?"
                " RETURNING stream_seq", (owner, epoch, p, epoch)).fetchone()  # fmt: skip
            if row is None:
                raise Fenced(f"partition {p}: a claim with an epoch at or after {epoch} won")
            return int(row[0])

        return self._write(fn)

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
        def fn(c: Conn) -> AlarmRecord | None:
            c.execute("UPDATE alarms SET acked_by = ?, acked_at = ? WHERE id = ?",
                      (by, at, alarm_id))  # fmt: skip
            row = c.execute(f"SELECT {_ALARM_COLS} FROM alarms WHERE id = ?",
                            (alarm_id,)).fetchone()  # fmt: skip
            return None if row is None else AlarmRecord(*row)

        return self._write(fn)

    def purge(self, history_before: float, rollup_before: float) -> tuple[int, int]:
        """Per drive, by its (drive, time) key, one short transaction each: the writer is
        not held for a scan of the whole history. Data events age with the history, but
        for the few that say where the drive's calibration stands (``KEPT_KINDS``: a
        ``cold_declared`` of a drive with no batch yet is also what its restore reads)."""
        last_block = math.floor(rollup_before / ROLLUP_S) - 1  # blocks ending by then
        rows = blocks = 0
        for (drive_id,) in self._reader().execute("SELECT id FROM drives").fetchall():

            def fn(c: Conn, d: str = drive_id) -> tuple[int, int]:
                n = c.execute("DELETE FROM history WHERE drive_id = ? AND t < ?",
                              (d, history_before)).rowcount  # fmt: skip
                c.execute("DELETE FROM events WHERE drive_id = ? AND t < ? AND kind NOT IN"
                          f" ({KEPT_KINDS})", (d, history_before))  # fmt: skip
                m = c.execute("DELETE FROM history_rollup WHERE drive_id = ? AND b <= ?",
                              (d, last_block)).rowcount  # fmt: skip
                return int(n), int(m)

            n, m = self._write(fn)
            rows, blocks = rows + n, blocks + m
        return rows, blocks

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

    def events_of_kinds(self, drive_id: str, kinds: tuple[str, ...]) -> list[DataEvent]:
        marks = ", ".join("?" for _ in kinds)
        rows = self._reader().execute(
            f"SELECT t, kind, detail FROM events WHERE drive_id = ? AND kind IN ({marks})"
            " ORDER BY id", (drive_id, *kinds)).fetchall()  # fmt: skip
        return [DataEvent(r[0], r[1], json.loads(r[2])) for r in rows]

    def checkpoint(self, drive_id: str) -> tuple[int, dict[str, Any]] | None:
        row = (
            self._reader()
            .execute("SELECT seq, snapshot FROM checkpoints WHERE drive_id = ?", (drive_id,))
            .fetchone()
        )
        return None if row is None else (int(row[0]), codec.decode(row[1]))

    def record_events(self, drive_id: str, created_at: float, events: list[DataEvent]) -> bool:
        def fn(c: Conn) -> bool:
            if self.dialect.share_drives:  # a delete under way finishes first (its lock)
                c.execute(self.dialect.share_drives, ([drive_id],))
            found = c.execute("SELECT 1 FROM drives WHERE id = ? AND created_at = ?",
                              (drive_id, created_at)).fetchone()  # fmt: skip
            if found is None:
                return False
            c.executemany(_INSERT_EVENT, _event_rows(drive_id, events))
            return True

        return self._write(fn)

    def save_snapshot(self, drive_id: str, seq: int, snapshot: dict[str, Any]) -> bool:
        text = codec.encode(snapshot)

        def fn(c: Conn) -> bool:
            cur = c.execute("UPDATE checkpoints SET snapshot = ? WHERE drive_id = ? AND seq = ?",
                            (text, drive_id, seq))  # fmt: skip
            return bool(cur.rowcount == 1)

        return self._write(fn)

    def history_buckets(
        self, drive_id: str, start: float, end: float, max_points: int
    ) -> dict[str, list[Any]]:
        """Rows in ``[start, end]`` aggregated in SQL into at most ``max_points`` buckets.

        Buckets of ``ROLLUP_MIN_BUCKET_S`` or wider come from the 10 s rollup: a block
        counts whole in the bucket holding its start (or the first, if it starts before
        ``start``), so the outer edges widen by less than one block. ``temperature_sd_k``
        is the RMS of the rows' standard deviations (the square root of their mean
        variance), K; None where no row of the bucket has one. ``implausible_fraction`` is
        the mean of the rows' flagged fractions, 1 (None likewise).
        """
        width = (end - start) / max_points
        d = self.dialect
        if width >= ROLLUP_MIN_BUCKET_S:
            edge = f"{d.greatest}(b * {ROLLUP_S!r}, ?)"
            n = f"CAST(SUM(n) AS {d.double})"  # PostgreSQL's SUM of BIGINT is NUMERIC
            aggs = ", ".join(f"SUM({f}_sum) / {n}, MIN({f}_min), MAX({f}_max)"
                             for f in HISTORY_FIELDS)  # fmt: skip
            var = (f"SUM(temperature_var_sum) /"
                   f" NULLIF(CAST(SUM(temperature_var_n) AS {d.double}), 0)")  # fmt: skip
            flagged = (f"SUM(implausible_sum) /"
                       f" NULLIF(CAST(SUM(implausible_n) AS {d.double}), 0)")  # fmt: skip
            sql = (
                f"SELECT {d.least}({d.floor_int(f'({edge} - ?) / ?')}, ?) AS k, MAX(t_last),"
                f" CAST(SUM(n) AS BIGINT), {aggs}, CAST(SUM(observable_sum) AS {d.double}) / {n},"
                f" {var}, {flagged} FROM history_rollup WHERE drive_id = ? AND b >= ? AND b <= ?"
                " GROUP BY k ORDER BY k"
            )
            args: tuple[Any, ...] = (start, start, width, max_points - 1, drive_id,
                                     math.floor(start / ROLLUP_S),
                                     math.floor(end / ROLLUP_S))  # fmt: skip
        else:
            aggs = ", ".join(f"AVG({f}), MIN({f}), MAX({f})" for f in HISTORY_FIELDS)
            sql = (
                f"SELECT {d.least}({d.floor_int('(t - ?) / ?')}, ?) AS k, MAX(t), COUNT(*),"
                f" {aggs}, AVG(CAST(observable AS {d.double})),"
                " AVG(temperature_sd_k * temperature_sd_k), AVG(implausible_fraction) FROM history"
                " WHERE drive_id = ? AND t >= ? AND t <= ? GROUP BY k ORDER BY k"
            )
            args = (start, width, max_points - 1, drive_id, start, end)
        rows = self._reader().execute(sql, args).fetchall()
        out: dict[str, list[Any]] = {"t": [r[1] for r in rows], "n": [r[2] for r in rows]}
        for k, f in enumerate(HISTORY_FIELDS):
            for j, stat in enumerate(("mean", "min", "max")):
                out[f"{f}_{stat}"] = [r[3 + 3 * k + j] for r in rows]
        out["observable_fraction"] = [r[-3] for r in rows]
        out["temperature_sd_k"] = [None if r[-2] is None else math.sqrt(max(r[-2], 0.0))
                                   for r in rows]  # fmt: skip
        out["implausible_fraction"] = [r[-1] for r in rows]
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
        return bool(self._write(lambda c: c.execute(
            "UPDATE tokens SET revoked_at = ? WHERE id = ? AND revoked_at IS NULL",
            (at, token_id)).rowcount == 1))  # fmt: skip

    def history(self, drive_id: str, start: float, end: float) -> list[HistoryRow]:
        rows = (
            self._reader()
            .execute(
                "SELECT t, temperature_c, rise_k, speed_rad_s, current_rms_a, observable,"
                " temperature_sd_k, implausible_fraction FROM history"
                " WHERE drive_id = ? AND t >= ? AND t <= ? ORDER BY t",
                (drive_id, start, end),
            )
            .fetchall()
        )
        return [HistoryRow(r[0], r[1], r[2], r[3], r[4], bool(r[5]), r[6], r[7]) for r in rows]

    def duty(self, drive_id: str, start: float, end: float) -> tuple[Any, Any, Any]:
        rows = (
            self._reader()
            .execute(
                "SELECT t, current_rms_a, speed_rad_s FROM history"
                " WHERE drive_id = ? AND t >= ? AND t <= ? ORDER BY t",
                (drive_id, start, end),
            )
            .fetchall()
        )
        a = np.array(rows, dtype=np.float64).reshape(-1, 3)
        return a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy()


_TOKEN_COLS = "id, digest, role, drives, label, created_at, revoked_at"


def _token(row: tuple[Any, ...]) -> TokenRecord:
    return TokenRecord(row[0], row[1], row[2], tuple(json.loads(row[3])), row[4], row[5], row[6])


def _apply_alarm(c: Conn, drive_id: str, a: AlarmUpdate) -> None:
    """One active alarm per drive and kind: raised, escalated or eased, and cleared; with
    the webhook deliveries each change owes, in the same transaction."""
    active = c.execute(
        "SELECT id, level FROM alarms WHERE drive_id = ? AND kind = ? AND cleared_at IS NULL",
        (drive_id, a.kind),
    ).fetchone()
    previous = "ok" if active is None else active[1]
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
    if previous != a.level:
        webhooks.enqueue_alarm(c, drive_id, a, previous)


class _BatchWrite:
    """One batch's transaction (:meth:`SqlStore.prepare_batch`), its rows prepared by the
    caller. The writer applies the batches of a group together, a statement per table
    (:meth:`write_all`): the writer thread then needs the interpreter a few times per
    commit rather than a few times per batch, while the event loop fills the next group."""

    __slots__ = ("rollup_sql", "drive_id", "history", "rollup", "checkpoint", "alarms",
                 "events", "position", "created_at", "share_drives")  # fmt: skip

    def __init__(self, rollup_sql: str, drive_id: str, history: list[tuple[Any, ...]],
                 rollup: tuple[str, float, float] | None, checkpoint: tuple[Any, ...],
                 alarms: list[AlarmUpdate], events: list[tuple[Any, ...]],
                 position: StreamPosition | None = None, created_at: float | None = None,
                 share_drives: str = "") -> None:  # fmt: skip
        self.rollup_sql, self.drive_id = rollup_sql, drive_id
        self.history, self.rollup, self.checkpoint = history, rollup, checkpoint
        self.alarms, self.events, self.position = alarms, events, position
        self.created_at, self.share_drives = created_at, share_drives

    def __call__(self, c: Conn) -> None:
        self.write_all(c, [self])

    @staticmethod
    def write_all(c: Conn, writes: list[_BatchWrite]) -> None:
        """Every write in order: the partitions' positions, history rows, then the rollup
        blocks they touched, the checkpoints (each counting its batch once), alarm changes
        and events. A write whose position its partition has passed was committed before
        (retried after a commit whose outcome was unknown): nothing of it is written
        again, neither its alarm changes nor its events. A write for a drive record that
        is gone (deleted, or deleted and created anew under its id) writes nothing but the
        position."""
        writes = [w for w in writes if w.position is None or _move_position(c, w.position)]
        if any(w.created_at is not None for w in writes):
            writes = _of_live_drives(c, writes)
        if not writes:
            return
        c.executemany(_INSERT_HISTORY, [row for w in writes for row in w.history])
        rollups = [w.rollup for w in writes if w.rollup is not None]
        if rollups:
            c.executemany(writes[0].rollup_sql, rollups)
        c.executemany(_UPSERT_CHECKPOINT, [w.checkpoint for w in writes])
        for w in writes:
            for a in w.alarms:
                _apply_alarm(c, w.drive_id, a)
        events = [e for w in writes for e in w.events]
        if events:
            c.executemany(_INSERT_EVENT, events)


def _event_rows(drive_id: str | None, events: list[DataEvent] | None) -> list[tuple[Any, ...]]:
    return [(drive_id, e.t, e.kind, json.dumps(e.detail)) for e in events or ()]


def _settle(fut: WriteFuture, value: Any, err: BaseException | None) -> None:
    """Give a write's future its outcome, unless its waiter gave up (cancelled it): the
    writer must go on for the others."""
    if fut.done():
        return
    try:
        if err is None:
            fut.set_result(value)
        else:
            fut.set_exception(err)
    except (InvalidStateError, asyncio.InvalidStateError):  # cancelled in between
        pass


def _of_live_drives(c: Conn, writes: list[_BatchWrite]) -> list[_BatchWrite]:
    """The writes whose drive record is still the one they were made for (by its
    ``created_at``), the drives locked against a delete until the commit."""
    ids = sorted({w.drive_id for w in writes if w.created_at is not None})
    if writes[0].share_drives:
        c.execute(writes[0].share_drives, (ids,))
    rows = c.execute(f"SELECT id, created_at FROM drives WHERE id IN ({', '.join('?' * len(ids))})",
                     ids).fetchall()  # fmt: skip
    live = {str(r[0]): float(r[1]) for r in rows}
    kept = []
    for w in writes:
        if w.created_at is None or live.get(w.drive_id) == w.created_at:
            kept.append(w)
        else:
            log.warning("drive %s: a batch for its record of %r not written: the drive was "
                        "deleted or created anew", w.drive_id, w.created_at)  # fmt: skip
    return kept


def _move_position(c: Conn, pos: StreamPosition) -> bool:
    """The partition's position to ``pos`` if ``pos``'s epoch on ``pos``'s stream still
    owns it (else :class:`Fenced`, and the transaction must not commit); never backwards:
    False if the partition is at or past it already (the message was committed before)."""
    cur = c.execute("UPDATE partitions SET stream_seq = ? WHERE p = ? AND epoch = ?"
                    " AND stream_id = ? AND stream_seq < ?",
                    (pos.stream_seq, pos.p, pos.epoch, pos.stream_id, pos.stream_seq))  # fmt: skip
    if cur.rowcount == 1:
        return True
    row = c.execute("SELECT stream_seq, epoch, stream_id FROM partitions WHERE p = ?",
                    (pos.p,)).fetchone()  # fmt: skip
    if row is None or (int(row[1]), str(row[2])) != (pos.epoch, pos.stream_id):
        owner = None if row is None else f"epoch {row[1]} of stream {row[2]!r}"
        raise Fenced(f"partition {pos.p}: owned by {owner}, not epoch {pos.epoch} of stream "
                     f"{pos.stream_id!r}")  # fmt: skip
    # Already at or past it: a message applied before (its checkpoint says so too).
    return False
