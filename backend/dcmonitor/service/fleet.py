"""The fleet: one runtime per drive, batches applied in seq order, exactly once.

The registry of drives (create, reconfigure, delete, load at start) and the ingest
orchestration: batches of one drive are serialised by that drive's lock. A batch is
filtered on the event loop (a long one on a worker thread) and its transaction queued
to the store's writer, which commits the batches of many drives together; it is
acknowledged only after its history rows and the checkpoint are committed
(:mod:`dcmonitor.service.ingest`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable
from typing import Any

import anyio.to_thread
import numpy as np

from dcmonitor.estimation.calibration import CALIBRATED_RA0_RELATIVE_SD
from dcmonitor.physics.motor_file import FieldUncertainty, motor_changes
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service import checkpoint, ingest
from dcmonitor.service.batch import Batch
from dcmonitor.service.commit import Commit, GroupCommitter
from dcmonitor.service.live import LiveHub
from dcmonitor.service.metrics import Metrics
from dcmonitor.service.raw_buffer import RawBuffer, check_span
from dcmonitor.service.refusals import DriveExists, DriveNotFound, refusal
from dcmonitor.service.runtime import DriveRuntime
from dcmonitor.service.schemas import DriveConfig, Estimate, IngestAck
from dcmonitor.service.store import (
    DataEvent,
    DriveRecord,
    Store,
    StoreError,
    StreamPosition,
    codec,
)

log = logging.getLogger("dcmonitor.fleet")
#: Batches up to this many samples are filtered on the event loop (well under a
#: millisecond per thousand samples: less than a hop to a worker thread costs under
#: load); longer ones on a worker thread, so that no batch holds up the others.
INLINE_SAMPLES = 20_000
#: Raw samples in one part of a span a scale-out worker sends (32 bytes each in its
#: answer: float64 t, va, ia in base64; NATS's default message limit is 1 MB).
RAW_PART_SAMPLES = 20_000


class Fleet:
    def __init__(
        self,
        store: Store,
        history_resolution_s: float,
        waveform_s: float = 0.2,
        live: LiveHub | None = None,
        max_batch_samples: int = 100_000,
        hot_start_rise_k: float | None = None,
        raw_buffer_s: float = 0.0,
    ) -> None:
        """``hot_start_rise_k``: where a drive without a usable checkpoint starts, K above
        ambient (None: at its warning threshold)."""
        self._hot_rise = hot_start_rise_k
        self._store = store
        self._committer = GroupCommitter(store)
        self._max_batch = max_batch_samples
        self._every = history_resolution_s
        self._waveform_s = waveform_s
        self._raw_s = raw_buffer_s
        self.live = live or LiveHub()
        self._drives: dict[str, DriveRuntime] = {}
        self.metrics: Metrics | None = None  # set by the app
        #: Whether a drive's batches are applied in this process (None: all of them). A
        #: scale-out API node owns none, a process of a sharded service its share.
        self.owns: Callable[[str], bool] | None = None
        #: The estimates of drives owned elsewhere, as their owners published them (an
        #: ``Estimate``, or its JSON until first read); None: every drive is owned here.
        self.remote: dict[str, Estimate | bytes] | None = None
        #: Sharded service: a change of a drive owned by another process (reconfigure,
        #: commission, delete) is done by that process, through :attr:`command`.
        self.route = False
        #: Called with (drive id, estimate, alarms changed) after each applied batch (a
        #: sharded service tells its other processes).
        self.on_estimate: Callable[[str, Estimate, bool], None] | None = None
        #: Called after a batch whose alarm changes (and their webhook deliveries) were
        #: committed here.
        self.on_alarms: Callable[[], None] | None = None
        #: Called after a drive is created, reconfigured or deleted (scale-out: tell the
        #: other nodes and the workers).
        self.on_change: Callable[[str], Awaitable[None]] | None = None
        #: Sends a command about a drive owned elsewhere to its owner (a scale-out worker,
        #: or another process of a sharded service) and returns its answer (else None).
        self.command: Callable[[str, dict[str, Any]], Awaitable[dict[str, Any]]] | None = None
        #: The samples of raw data one answer of a drive's owner carries (a scale-out
        #: worker's messages are limited in size); a span comes in parts of this many.
        self.raw_part_samples = RAW_PART_SAMPLES

    def _build(self, drive_id: str, config: DriveConfig, created_at: float | None,
               hot: bool = False) -> DriveRuntime:  # fmt: skip
        rise = None
        if hot:
            rise = config.limits.warning_rise_k if self._hot_rise is None else self._hot_rise
        rt = DriveRuntime.build(drive_id, config, rise)
        rt.created_at = created_at
        rt.waveform_s = self._waveform_s
        rt.raw = RawBuffer(self._raw_s)
        return rt

    def _mine(self, drive_id: str) -> bool:
        return self.owns is None or self.owns(drive_id)

    def load(self) -> None:
        """Build every stored drive's estimator and resume it from its checkpoint (a drive
        owned by another process: its configuration only)."""
        for rec in self._store.list_drives():
            if self._mine(rec.id):
                self._drives[rec.id] = self._restore(rec, first=True)
            else:
                config = DriveConfig.model_validate(rec.config)
                self._drives[rec.id] = self._build(rec.id, config, rec.created_at)

    def _restore(self, rec: DriveRecord, first: bool = False) -> DriveRuntime:
        """A stored drive's runtime, resumed from its checkpoint (blocking store reads).

        Without a usable checkpoint (none, or corrupt) a drive starts hot, never cold:
        its history is unknown, so it is assumed as warm as its warning threshold. With
        ``first`` (the runtime this process goes on with), a drive that never had a batch
        starts as it was created, as a new one: at ambient, its first run calibrating Ra0
        if configured cold at creation or declared cold since (its ``cold_declared``
        event).
        """
        config = DriveConfig.model_validate(rec.config)
        rt = self._build(rec.id, config, rec.created_at)
        stats = self._store.ingest_stats(rec.id)  # the seq, even if the snapshot is bad
        if first and stats is None:  # no checkpoint either: it never had a batch
            # From 0, not the record's creation: a scale-out worker stamps the event, an
            # API node the record (their clocks may differ); a former drive's events went
            # with it (create_drive).
            events = self._store.events(rec.id, 0.0, math.inf)
            if any(e.kind == "cold_declared" for e in events):
                rt.cold.arm("declared cold")
            elif config.cold_at_creation:
                rt.cold.arm("new drive")
            return rt
        try:
            cp = self._store.checkpoint(rec.id)
            if cp is None:
                raise ValueError("no checkpoint")
            if checkpoint.adopt_ra0(rt, cp[1]):  # a calibration the record missed
                config = rt.config
                self._store.update_drive(DriveRecord(rec.id, config.model_dump(mode="json"),
                                                     rec.created_at, time.time()))  # fmt: skip
            checkpoint.resume(rt, cp[1])
            rt.start, rt.resumed = "checkpoint", True
        except Exception as e:  # any way a checkpoint can be unusable: never fatal
            log.warning("drive %s: %s; hot start", rec.id, e or type(e).__name__)
            rt = self._build(rec.id, config, rec.created_at, hot=True)
        rt.last_seq = None if stats is None else stats.last_seq
        for a in self._store.alarms(active=True, drive_id=rec.id):
            rt.alarm_state[a.kind] = a.level
        return rt

    async def checkpoint_estimate(self, drive_id: str) -> Estimate | None:
        """The drive's estimate as its last committed checkpoint has it, read afresh from
        the store (the runtime this fleet holds is left as it is); None without one."""
        rec = await anyio.to_thread.run_sync(self._store.get_drive, drive_id)
        if rec is None:
            return None
        rt = await anyio.to_thread.run_sync(self._restore, rec)
        return rt.estimate()

    async def adopt(self, drive_id: str) -> DriveRuntime:
        """The drive's runtime, restored from the store if this fleet does not hold it yet
        (a scale-out worker takes its drives over as their batches come)."""
        rt = self._drives.get(drive_id)
        if rt is not None:
            return rt
        rec = await anyio.to_thread.run_sync(self._store.get_drive, drive_id)
        if rec is None:
            raise DriveNotFound(drive_id)
        restored = await anyio.to_thread.run_sync(self._restore, rec, True)
        return self._drives.setdefault(drive_id, restored)

    async def forget(self, drive_ids: list[str]) -> None:
        """Drop these drives' runtimes (another worker owns them now, or their record
        changed); nothing is stored. A batch in progress finishes first (the drive's
        lock), so that a runtime adopted afresh starts from its commit."""
        for drive_id in drive_ids:
            rt = self._drives.get(drive_id)
            if rt is None:
                continue
            async with rt.lock:
                if self._drives.get(drive_id) is rt:
                    del self._drives[drive_id]

    async def follow_record(self, drive_id: str) -> None:
        """The drive's record changed elsewhere (a scale-out worker hears it from an API
        node): a drive reconfigured or commissioned goes on under its new configuration
        as :meth:`reconfigure` would (the thermal memory and the raw samples stay); a
        drive deleted, or created anew under its id, is dropped, adopted afresh with its
        next batch. A change this fleet made itself, such as a calibration it recorded,
        changes nothing."""
        rt = self._drives.get(drive_id)
        if rt is None:
            return
        async with rt.lock:  # after a batch in progress, and its record write
            if self._drives.get(drive_id) is not rt:
                return
            rec = await anyio.to_thread.run_sync(self._store.get_drive, drive_id)
            if rec is None or rec.created_at != rt.created_at:
                del self._drives[drive_id]  # adopted afresh with its next batch
                return
            stored = DriveConfig.model_validate(rec.config)
            # A calibration the record lost (overwritten by a change made from the record
            # before it) is kept, and written again after the next batch.
            kept = checkpoint.with_calibration(stored, rt.config.motor.Ra0,
                                               rt.config.estimator.ra0_relative_sd,
                                               rt.ra0_replaced)  # fmt: skip
            config = stored if kept is None else kept
            if config == rt.config:
                return
            new = self._carried_over(rt, config)
            new.config_changed = rt.config_changed or kept is not None
            self._drives[drive_id] = new

    def runtime(self, drive_id: str) -> DriveRuntime:
        try:
            return self._drives[drive_id]
        except KeyError:
            raise DriveNotFound(drive_id) from None

    def has(self, drive_id: str) -> bool:
        return drive_id in self._drives

    async def exists(self, drive_id: str) -> bool:
        return self.has(drive_id)

    def ids(self) -> list[str]:
        return sorted(self._drives)

    def metrics_view(self) -> list[tuple[str, Estimate | None, int, int | None]]:
        """(drive id, estimate, active alarms, numeric resets of its filter since this process
        took it on, None where another process owns it) of every drive, from one snapshot
        of the fleet: a drive deleted meanwhile is simply left out."""
        out = []
        for drive_id, rt in sorted(dict(self._drives).items()):
            resets: int | None = None
            try:
                mine = self._mine(drive_id)
                est = rt.estimate() if mine else self._remote(drive_id)
                if mine:
                    resets = rt.estimator.counters.numeric_resets
            except Exception:  # a batch in progress on another thread: this scrape skips it
                est = None
            alarms = sum(lv != "ok" for lv in rt.alarm_state.values())
            if not mine:  # owned elsewhere: its owner's alarm level, as published
                alarms = 0 if est is None or est.alarm == "ok" else 1
            out.append((drive_id, est, alarms, resets))
        return out

    async def create(self, drive_id: str, config: DriveConfig) -> DriveRecord:
        now = time.time()
        rec = DriveRecord(drive_id, config.model_dump(mode="json"), now, now)
        # The store decides: a scale-out node may still hold a drive that another node
        # deleted a moment ago (its notice on the way).
        if not await anyio.to_thread.run_sync(self._store.create_drive, rec):
            raise DriveExists(drive_id)
        rt = self._build(drive_id, config, now)
        if config.cold_at_creation:
            rt.cold.arm("new drive")  # its first run is cold: calibrate Ra0 from it
        self._drives[drive_id] = rt
        await self._changed(drive_id)
        return rec

    async def raw_window(self, drive_id: str, start: float, end: float
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """The drive's raw samples in [start, end], epoch s (copies; :class:`SpanError`)."""
        if self.command is not None and not self._mine(drive_id):
            return await self._raw_in_parts(drive_id, start, end)
        rt = await self._locked(drive_id)
        try:
            return rt.raw.window(start, end)
        finally:
            rt.lock.release()

    async def _raw_in_parts(self, drive_id: str, start: float, end: float
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """:meth:`raw_window` of a drive owned elsewhere (a scale-out worker, another
        process of a sharded service), asked for in parts of :attr:`raw_part_samples` (a
        message each) and checked whole here."""
        assert self.command is not None
        parts: list[dict[str, np.ndarray]] = []
        got_n = 0
        while True:
            got = await self.command(drive_id, {"op": "raw_part", "start": start, "end": end,
                                                "skip": got_n,
                                                "limit": self.raw_part_samples})  # fmt: skip
            part = codec.decode(got["arrays"])
            parts.append(part)
            got_n += part["t"].size
            if part["t"].size < self.raw_part_samples:
                break
        t, va, ia = (np.concatenate([p[k] for p in parts]) for k in ("t", "va", "ia"))
        check_span(t, start, end)
        return t, va, ia

    async def declare_cold(self, drive_id: str) -> None:
        """An admin says the motor is at ambient now: calibrate Ra0 from its next run."""
        if self.command is not None and not self._mine(drive_id):  # its owner's calibrator
            await self.command(drive_id, {"op": "cold"})
            return
        rt = await self._locked(drive_id)
        try:
            before = rt.cold.copy()
            rt.cold.arm("declared cold")
            try:
                await self._store_cold_declared(rt)
            except BaseException:
                rt.cold = before  # not stored: not armed, the caller told
                raise
        finally:
            rt.lock.release()

    async def _store_cold_declared(self, rt: DriveRuntime) -> None:
        """Store an arm by declare-cold now, not with the next batch, so that a restart or
        a takeover before it keeps it: in the checkpoint, and as a ``cold_declared`` event
        (a drive with no batch yet has no checkpoint; its restore reads the event,
        :meth:`_restore`). A drive deleted or created anew meanwhile is a
        :class:`DriveNotFound`; a checkpoint a later batch replaced (a scale-out worker
        whose partition moved on) a :class:`StoreError`, to retry."""
        drive_id = rt.drive_id
        if rt.last_seq is not None and not await anyio.to_thread.run_sync(
            self._store.save_snapshot, drive_id, rt.last_seq, checkpoint.compose(rt)
        ):
            raise StoreError(
                f"drive {drive_id}: a batch after seq {rt.last_seq} was committed "
                "by another process (its partition moving); declare it cold again"
            )
        if rt.created_at is not None and not await anyio.to_thread.run_sync(
            self._store.record_events,
            drive_id,
            rt.created_at,
            [DataEvent(time.time(), "cold_declared", {})],
        ):
            raise DriveNotFound(drive_id)

    async def waveform(self, drive_id: str) -> dict[str, Any]:
        """The last ``waveform_s`` of raw ``va`` (V), ``ia`` (A) and the filter's ``ia_hat``
        (A) at ``t`` (s): from the drive's runtime, or from its owner's."""
        if self.command is not None and not self._mine(drive_id):
            return await self.command(drive_id, {"op": "waveform"})
        rt = await self._locked(drive_id)
        try:  # a consistent view between batches, copied; replayed outside the lock
            recent = list(rt.recent)
        finally:
            rt.lock.release()
        return await anyio.to_thread.run_sync(rt.waveform, recent)

    async def serve_command(self, drive_id: str, request: dict[str, Any]) -> dict[str, Any]:
        """The owner's side of :attr:`command`: a scale-out worker's for a drive of its
        partitions, a sharded service's process for one of its drives."""
        await self.adopt(drive_id)
        op = request.get("op")
        if op == "cold":
            await self.declare_cold(drive_id)
            return {"calibration": "armed"}
        if op == "waveform":
            return await self.waveform(drive_id)
        if op == "estimate":
            est = self.estimate(drive_id)
            return {"estimate": None if est is None else est.model_dump_json()}
        if op == "held":
            return await self.held(drive_id)
        if op == "raw_part":
            start, end = float(request["start"]), float(request["end"])
            rt = await self._locked(drive_id)
            try:
                rt.raw.check_held(start, end)
                t, va, ia = rt.raw.samples(start, end, int(request["skip"]),
                                           int(request["limit"]))  # fmt: skip
            finally:
                rt.lock.release()
            return {"arrays": codec.encode({"t": t, "va": va, "ia": ia})}
        if op == "reconfigure":
            return _record_out(await self.reconfigure(drive_id, request["patch"]))
        if op == "commission":
            uncertainty = {k: FieldUncertainty.model_validate(v)
                           for k, v in request["uncertainty"].items()}  # fmt: skip
            return _record_out(await self.commission(
                drive_id, MotorParameters.model_validate(request["motor"]), uncertainty,
                request["note"], request["by"]))  # fmt: skip
        if op == "delete":
            await self.delete(drive_id)
            return {}
        raise ValueError(f"op: unknown command {op!r}")

    async def _locked(self, drive_id: str) -> DriveRuntime:
        """The drive's present runtime, its lock held (re-read after waiting: a PATCH may
        have replaced it, a DELETE removed it). The caller releases ``rt.lock``."""
        rt = self.runtime(drive_id)
        await rt.lock.acquire()
        cur = self._drives.get(drive_id)
        if cur is None or cur.lock is not rt.lock:
            rt.lock.release()
            raise DriveNotFound(drive_id)
        return cur

    async def commission(self, drive_id: str, motor: MotorParameters,
                         uncertainty: dict[str, FieldUncertainty], note: str,
                         by: str) -> DriveRecord:  # fmt: skip
        """Configure a commissioned ``motor`` with a ``commissioned`` event of every changed
        field (old values read under the drive's lock). An uncertainty of ``Ra0`` becomes
        the estimator's ``ra0_relative_sd`` (at least the calibrated 0.005)."""
        if self.route and self.command is not None and not self._mine(drive_id):
            return _record_in(await self.command(drive_id, {
                "op": "commission", "motor": motor.model_dump(), "note": note, "by": by,
                "uncertainty": {k: v.model_dump() for k, v in uncertainty.items()}}))  # fmt: skip
        rt = await self._locked(drive_id)
        try:
            patch: dict[str, Any] = {"motor": motor.model_dump()}
            detail: dict[str, Any] = {
                "changes": motor_changes(rt.config.motor, motor),
                "uncertainty": {k: v.model_dump() for k, v in uncertainty.items()},
                "note": note, "by": by}  # fmt: skip
            if "Ra0" in uncertainty:
                sd = min(max(uncertainty["Ra0"].relative_sd, CALIBRATED_RA0_RELATIVE_SD), 0.5)
                patch["estimator"] = rt.config.estimator.model_dump() | {"ra0_relative_sd": sd}
                detail["ra0_relative_sd"] = sd
            event = DataEvent(time.time(), "commissioned", detail)
            return await self._reconfigure_locked(rt, patch, [event])
        finally:
            rt.lock.release()

    async def reconfigure(self, drive_id: str, patch: dict[str, Any]) -> DriveRecord:
        """Merge ``patch`` into the configuration; the thermal memory carries over."""
        if self.route and self.command is not None and not self._mine(drive_id):
            stored = await anyio.to_thread.run_sync(self._store.get_drive, drive_id)
            if stored is None:
                raise DriveNotFound(drive_id)
            DriveConfig.model_validate(stored.config | patch)  # refused here, naming the field
            return _record_in(await self.command(drive_id, {"op": "reconfigure", "patch": patch}))
        rt = await self._locked(drive_id)
        try:
            return await self._reconfigure_locked(rt, patch, None)
        finally:
            rt.lock.release()

    async def _reconfigure_locked(self, rt: DriveRuntime, patch: dict[str, Any],
                                  events: list[DataEvent] | None) -> DriveRecord:  # fmt: skip
        """:meth:`reconfigure` with the drive's lock held (the caller releases it), the new
        configuration recorded with ``events`` in one transaction."""
        drive_id = rt.drive_id
        stored = await anyio.to_thread.run_sync(self._store.get_drive, drive_id)
        if stored is None:
            raise DriveNotFound(drive_id)
        # A scale-out API node merges into the record: the worker's cold calibration and
        # other nodes' changes are there, not in this node's runtime.
        base = rt.config.model_dump() if self._mine(drive_id) else stored.config
        config = DriveConfig.model_validate(base | patch)
        rec = DriveRecord(drive_id, config.model_dump(mode="json"), stored.created_at,
                          time.time())  # fmt: skip
        new = self._carried_over(rt, config)
        if not await anyio.to_thread.run_sync(self._store.update_drive, rec, events):
            raise DriveNotFound(drive_id)  # deleted (or created anew) since it was read
        self._drives[drive_id] = new
        await self._changed(drive_id)
        return rec

    def _carried_over(self, rt: DriveRuntime, config: DriveConfig) -> DriveRuntime:
        """A runtime of ``config`` that goes on from ``rt`` (its lock too): the thermal
        memory, the cooling detector's learnt model, the refinement (for the same motor),
        alarms, an armed calibration, the recent and raw samples and the seqs."""
        new = self._build(rt.drive_id, config, rt.created_at)
        new.alarm_state = rt.alarm_state
        new.recent, new.mean_current_a = rt.recent, rt.mean_current_a
        new.applied = rt.applied
        new.start, new.resumed = rt.start, rt.resumed
        snap = checkpoint.for_estimator(rt.estimator.snapshot(), new.estimator)
        new.estimator.restore(snap, other_parameters=True)
        if rt.cooling is not None and new.cooling is not None:  # its learnt model stays
            new.cooling.restore(rt.cooling.snapshot())
        same_motor = config.motor == rt.config.motor and config.ambient_c == rt.config.ambient_c
        if rt.refiner is not None and new.refiner is not None and same_motor:
            new.refiner.restore(rt.refiner.snapshot())  # a new motor starts it afresh
        new.apply_refinement()
        new.cold = rt.cold  # an armed calibration (and its window) stays armed
        new.raw = rt.raw
        new.last_seq = rt.last_seq
        new.ra0_replaced = rt.ra0_replaced
        new.config_changed = rt.config_changed
        new.lock = rt.lock
        return new

    async def delete(self, drive_id: str) -> None:
        if self.route and self.command is not None and not self._mine(drive_id):
            await self.command(drive_id, {"op": "delete"})
            return
        rt = await self._locked(drive_id)
        try:
            await anyio.to_thread.run_sync(self._store.delete_drive, drive_id)
            if self._drives.get(drive_id) is rt:  # not a drive created anew meanwhile
                del self._drives[drive_id]
        finally:
            rt.lock.release()
        await self._changed(drive_id)

    async def _changed(self, drive_id: str) -> None:
        if self.on_change is not None:
            await self.on_change(drive_id)

    async def refresh(self, drive_id: str) -> None:
        """Another node or process created, reconfigured or deleted the drive: follow the
        store's record (a drive of this process's that it does not hold yet: adopted)."""
        if self._mine(drive_id):
            if self.owns is not None and drive_id not in self._drives:
                try:
                    await self.adopt(drive_id)
                except DriveNotFound:
                    pass
            return
        rec = await anyio.to_thread.run_sync(self._store.get_drive, drive_id)
        if rec is None:
            self._drives.pop(drive_id, None)
            if self.remote is not None:
                self.remote.pop(drive_id, None)
            return
        cur = self._drives.get(drive_id)
        config = DriveConfig.model_validate(rec.config)
        if cur is not None and cur.created_at != rec.created_at and self.remote is not None:
            self.remote.pop(drive_id, None)  # the former drive's estimate
        if cur is None or cur.config != config or cur.created_at != rec.created_at:
            rt = self._build(drive_id, config, rec.created_at)
            if cur is not None:
                rt.lock = cur.lock
            self._drives[drive_id] = rt

    def estimate(self, drive_id: str) -> Estimate | None:
        """The drive's latest estimate: its runtime's, or for a drive owned elsewhere the
        one its owner published last (None before the first)."""
        rt = self.runtime(drive_id)
        if not self._mine(drive_id):
            return self._remote(drive_id)
        return rt.estimate()

    async def held(self, drive_id: str) -> dict[str, Any]:
        """The span of raw samples the drive's runtime holds (``raw``: [start, end] epoch s,
        or None) and its last sample's time (``last_t``, epoch s, or None); in a sharded
        service its owner's."""
        if self.command is not None and not self._mine(drive_id):
            self.runtime(drive_id)  # an unknown drive: 404 here
            return await self.command(drive_id, {"op": "held"})
        rt = self.runtime(drive_id)
        extent = rt.raw.extent()
        return {"raw": None if extent is None else list(extent),
                "last_t": rt.estimator.last_time_s}  # fmt: skip

    async def latest_estimate(self, drive_id: str) -> Estimate | None:
        """:meth:`estimate`, but in a sharded service asked of the drive's process: that of
        the batch it acknowledged last, not the one it told the others a moment ago."""
        if self.route and self.command is not None and not self._mine(drive_id):
            self.runtime(drive_id)  # an unknown drive: 404 here
            got = await self.command(drive_id, {"op": "estimate"})
            return None if got["estimate"] is None else Estimate.model_validate_json(
                got["estimate"])  # fmt: skip
        return self.estimate(drive_id)

    def _remote(self, drive_id: str) -> Estimate | None:
        if self.remote is None:
            return None
        est = self.remote.get(drive_id)
        if isinstance(est, bytes):  # decoded when first read, not as each one arrives
            est = self.remote[drive_id] = Estimate.model_validate_json(est)
        return est

    def commit_write(self, write: Any) -> Commit:
        """Commit a store write (``Store.position_write``'s, say) with the next group."""
        return self._committer.commit(write)

    def check(self, drive_id: str, batch: Batch, after_t: float | None = None) -> None:
        """Refuse a batch before anything is applied (:func:`ingest.check`)."""
        ingest.check(self.runtime(drive_id), batch, self._max_batch, after_t)

    async def precheck(self, batches: list[tuple[str, Batch]]) -> None:
        """Nothing more: :meth:`check` judged every batch with its drive's state."""

    def count_rejected(self, reason: str) -> None:
        """A batch refused before it reached :meth:`ingest` (validation, rights), counted."""
        if self.metrics is not None:
            self.metrics.rejected.labels(reason).inc()

    async def ingest_json(self, drive_id: str, batch: Batch, transport: str = "http") -> bytes:
        return (await self.ingest(drive_id, batch, transport)).model_dump_json().encode()

    async def ingest(self, drive_id: str, batch: Batch, transport: str = "http",
                     position: StreamPosition | None = None) -> IngestAck:  # fmt: skip
        """Apply one batch (or acknowledge a retry); counted in the metrics either way.
        ``position``: its place in the scale-out stream, committed with it."""
        t0 = time.perf_counter()
        try:
            ack = await self._ingest(drive_id, batch, position)
        except BaseException as e:
            self.count_rejected((refusal(e) or (500, "", "storage"))[2])
            raise
        if self.metrics is not None:
            self.metrics.ingested(bool(ack.duplicate), batch.size, transport,
                                  time.perf_counter() - t0)  # fmt: skip
        return ack

    async def _ingest(self, drive_id: str, batch: Batch,
                      position: StreamPosition | None) -> IngestAck:  # fmt: skip
        self.check(drive_id, batch)
        rt = await self._locked(drive_id)
        try:
            if rt.is_duplicate(batch.seq):
                return IngestAck(drive_id=drive_id, seq=batch.seq, accepted=False,
                                 duplicate=True, estimate=rt.estimate())  # fmt: skip
            self.check(drive_id, batch)  # again, under the lock
            saved = rt.save()
            try:
                if batch.size <= INLINE_SAMPLES:
                    done = ingest.apply(rt, batch, self._every, saved[0])
                else:
                    done = await anyio.to_thread.run_sync(
                        ingest.apply, rt, batch, self._every, saved[0])  # fmt: skip
                commit = ingest.submit(self._committer, self._store, rt, batch, done, position)
            except BaseException:
                rt.restore(saved)  # nothing of a failed batch remains
                raise
            try:
                await outcome(commit)
            except BaseException:
                if not _succeeded(commit):
                    rt.restore(saved)
                    raise
                _keep(rt, batch, done)  # committed, then cancelled: the runtime keeps it
                raise
            _keep(rt, batch, done)
            if rt.config_changed:
                await anyio.to_thread.run_sync(ingest.write_calibrated_record, self._store, rt)
                await self._changed(drive_id)  # other processes and nodes follow the record
            if done.alarms and self.on_alarms is not None:
                self.on_alarms()
            est = done.estimate
            if est is not None and self.live.wants(drive_id):
                self.live.publish(drive_id, est.model_dump(), alarms_changed=bool(done.changes))
            if est is not None and self.on_estimate is not None:
                self.on_estimate(drive_id, est, bool(done.changes))
            return IngestAck(drive_id=drive_id, seq=batch.seq, accepted=True, duplicate=False,
                             estimate=est)  # fmt: skip
        finally:
            rt.lock.release()


def _record_out(rec: DriveRecord) -> dict[str, Any]:
    return {"id": rec.id, "config": rec.config, "created_at": rec.created_at,
            "updated_at": rec.updated_at}  # fmt: skip


def _record_in(got: dict[str, Any]) -> DriveRecord:
    return DriveRecord(got["id"], got["config"], got["created_at"], got["updated_at"])


def _keep(rt: DriveRuntime, batch: Batch, done: ingest.Applied) -> None:
    """A committed batch becomes the runtime's."""
    rt.alarm_state = done.alarm_state
    rt.mark_applied(batch.seq)
    rt.raw.append(batch.t0, batch.dt, batch.va, batch.ia)


def _succeeded(commit: Commit) -> bool:
    return commit.done() and not commit.cancelled() and commit.exception() is None


async def outcome(commit: Commit) -> None:
    """Wait for a queued commit, raising its error. Cancelled meanwhile, it still waits for
    the outcome before the cancellation goes on: whether the batch was committed decides
    whether the runtime keeps it (:func:`_succeeded`), so the caller must not guess."""
    waiting = asyncio.wrap_future(commit)
    try:
        await asyncio.shield(waiting)
    except asyncio.CancelledError:
        while not waiting.done():
            try:
                await asyncio.shield(waiting)
            except asyncio.CancelledError:
                continue
        raise
