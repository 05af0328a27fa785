"""One batch through a drive: checked, filtered, its alarms evaluated, committed.

The ingest orchestration of :class:`~dcmonitor.service.fleet.Fleet` calls these with
the drive's lock held. :func:`check` refuses a batch before anything changes;
:func:`apply` applies it to the runtime (no I/O) and :func:`submit` queues its history,
alarms, events and checkpoint as one transaction; the alarm state is returned rather
than applied, so that a failed commit leaves nothing behind (the caller restores the
rest).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Protocol

from dcmonitor.estimation.estimator import InvalidSamplesError
from dcmonitor.service import alarms as alarm_logic
from dcmonitor.service.batch import Batch
from dcmonitor.service.commit import Commit, GroupCommitter
from dcmonitor.service.refusals import TimeWentBack
from dcmonitor.service.runtime import DriveRuntime
from dcmonitor.service.schemas import Estimate, IngestAck
from dcmonitor.service.store import (
    AlarmUpdate,
    DataEvent,
    DriveRecord,
    HistoryRow,
    Store,
    StreamPosition,
)

log = logging.getLogger("dcmonitor.ingest")


class Ingestor(Protocol):
    """What the transports hand batches to: the fleet (embedded: applied and committed
    before the ack) or a stream publisher (scale-out: durable in the stream)."""

    async def exists(self, drive_id: str) -> bool: ...
    def check(self, drive_id: str, batch: Batch, after_t: float | None = None) -> None: ...
    def count_rejected(self, reason: str) -> None: ...
    async def precheck(self, batches: list[tuple[str, Batch]]) -> None: ...
    async def ingest(self, drive_id: str, batch: Batch, transport: str = "http") -> IngestAck: ...
    async def ingest_json(self, drive_id: str, batch: Batch, transport: str = "http") -> bytes:
        """:meth:`ingest`, its ack as the JSON an HTTP answer sends."""


#: How far (s) a batch may end after the service's clock: gateway clocks drift a little.
MAX_FUTURE_S = 300.0


def check(rt: DriveRuntime, batch: Batch, max_batch: int,
          after_t: float | None = None) -> None:  # fmt: skip
    """Refuse a batch before anything is applied (size, time bounds, seq and time order);
    ``after_t``: the end (s) of an earlier batch of the same request, if any."""
    check_bounds(batch, max_batch)
    check_order(rt, batch.seq, batch.t0, after_t)


def check_order(rt: DriveRuntime, seq: int, t0: float, after_t: float | None = None) -> None:
    """Refuse a batch ``seq`` starting at ``t0`` (s) that is older than the drive's last
    (a retry of an applied one passes: it is acknowledged as a duplicate)."""
    last = rt.estimator.last_time_s if after_t is None else after_t
    if rt.is_duplicate(seq):
        return
    if rt.last_seq is not None and seq < rt.last_seq:
        raise TimeWentBack(
            f"seq: {seq} is older than the last applied {rt.last_seq} and was never applied"
        )
    if last is not None and t0 <= last:
        raise TimeWentBack(f"t0: {t0!r} s is not after the drive's last sample ({last!r} s)")


def check_stateless(batch: Batch, max_batch: int, after_t: float | None) -> None:
    """What a process that does not hold the drive checks: :func:`check_bounds`, and that
    the batch starts after ``after_t`` (s), the end of the request's earlier batch of it."""
    if after_t is not None and batch.t0 <= after_t:
        raise TimeWentBack(f"t0: {batch.t0!r} s is not after the request's earlier "
                           f"batch of the drive ({after_t!r} s)")  # fmt: skip
    check_bounds(batch, max_batch)


def check_bounds(batch: Batch, max_batch: int) -> None:
    """What :func:`check` refuses without the drive's state: a batch too long, or ending too
    far after the service's clock (an ingest node checks this much)."""
    t_end = batch.t_end
    if t_end > time.time() + MAX_FUTURE_S:
        # A batch stamped far ahead would block the drive's real batches for good.
        raise InvalidSamplesError(
            f"t0: the batch ends at {t_end!r} s, more than {MAX_FUTURE_S:.0f} s after "
            "the service's clock (is the gateway's clock set?)"
        )
    if batch.size > max_batch:
        raise InvalidSamplesError(
            f"va: {batch.size} samples exceed max_batch_samples ({max_batch})"
        )


def gap_events(rt: DriveRuntime, batch: Batch) -> list[DataEvent]:
    """A seq skipped (batches that never came) or a pause in the samples, as events."""
    out = []
    if rt.last_seq is not None and batch.seq > rt.last_seq + 1:
        out.append(DataEvent(batch.t0, "seq_gap", {
            "missing_from_seq": rt.last_seq + 1, "missing_to_seq": batch.seq - 1}))  # fmt: skip
    last_t = rt.estimator.last_time_s
    if last_t is not None and batch.t0 - last_t > rt.config.estimator.max_step_s:
        out.append(DataEvent(batch.t0, "time_gap", {
            "from_t": last_t, "to_t": batch.t0, "gap_s": batch.t0 - last_t}))  # fmt: skip
    return out


@dataclass
class Applied:
    """What one batch did to a drive's runtime, to be committed as one transaction."""

    rows: list[HistoryRow]
    checkpoint: dict[str, Any]
    alarms: list[AlarmUpdate]
    events: list[DataEvent]
    estimate: Estimate | None  # with the alarm level of ``alarm_state``
    alarm_state: dict[str, str]
    changes: list[alarm_logic.AlarmChange]


def apply(rt: DriveRuntime, batch: Batch, every_s: float, before: dict[str, Any]) -> Applied:
    """Filter the batch and evaluate its alarms (no I/O: the caller commits).

    Runs with the drive's lock held; the alarm state is returned, not applied, so
    that a failed commit leaves the runtime as it was (the caller restores the rest).
    """
    events = gap_events(rt, batch)
    last_t = rt.estimator.last_time_s
    if (rt.start == "checkpoint" and rt.resumed and last_t is not None
            and batch.t0 - last_t > rt.config.estimator.max_step_s):  # fmt: skip
        # The first batch after a restart: the downtime is taken as standstill.
        rt.estimator.rest_until(batch.t0 - batch.dt)
    rows, snap, quality_events = rt.apply(batch, every_s, before)
    events += quality_events
    alarm_state = dict(rt.alarm_state)
    est = rt.estimate()
    changes = [] if est is None else alarm_logic.evaluate(est, rt.config.limits, alarm_state)
    updates = [AlarmUpdate(c.kind, c.level, c.value, c.threshold, est.t)
               for c in changes if est is not None]  # fmt: skip
    if est is not None:  # with the alarm level about to be committed (a fresh model)
        est.alarm = alarm_logic.worst(alarm_state)
    return Applied(rows, snap, updates, events, est, alarm_state, changes)


def submit(committer: GroupCommitter, store: Store, rt: DriveRuntime, batch: Batch,
           applied: Applied, position: StreamPosition | None = None) -> Commit:  # fmt: skip
    """Queue the batch's transaction (with its stream ``position``, in scale-out); the
    future completes once it is durable. In scale-out the drive's record is checked in
    the transaction too: an API node may delete the drive (and create it anew) while its
    worker applies a batch; in the embedded service its owner does both, in turn."""
    created_at = None if position is None else rt.created_at
    return committer.commit(store.prepare_batch(
        rt.drive_id, batch.seq, applied.rows, applied.checkpoint, applied.alarms,
        samples=batch.size, events=applied.events, position=position,
        created_at=created_at))  # fmt: skip


def write_calibrated_record(store: Store, rt: DriveRuntime) -> None:
    """After a committed batch whose cold calibration changed Ra0: the drive's record
    follows (blocking). The checkpoint just committed holds the Ra0 already, so a crash or
    a store error here is repaired at the next start (:func:`checkpoint.adopt_ra0`); the
    batch is committed and must not be reported as failed."""
    rt.config_changed = False
    try:
        stored = store.get_drive(rt.drive_id)
        if stored is not None and rt.created_at in (None, stored.created_at):  # not made anew
            store.update_drive(DriveRecord(rt.drive_id, rt.config.model_dump(mode="json"),
                                           stored.created_at, time.time()))  # fmt: skip
    except Exception as e:  # noqa: BLE001 (logged; repaired at the next start)
        log.warning("drive %s: calibrated Ra0 not written to its record: %s", rt.drive_id, e)
