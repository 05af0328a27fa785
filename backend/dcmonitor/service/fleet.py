"""The fleet: one estimator per drive, batches applied in seq order, exactly once.

Batches of one drive are serialised by that drive's lock; different drives
run in parallel on worker threads (the EKF kernel releases the GIL). A batch
is acknowledged only after its history rows and the estimator checkpoint are
committed.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field
from typing import Any

import anyio.to_thread
import numpy as np

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.service.schemas import (
    DriveConfig,
    Estimate,
    IngestAck,
    Limits,
    SampleBatch,
    finite_or_none,
)
from dcmonitor.service.store import DriveRecord, HistoryRow, Store

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


class DriveNotFound(LookupError):
    def __init__(self, drive_id: str) -> None:
        super().__init__(f"drive '{drive_id}' not found")
        self.drive_id = drive_id


class DriveExists(ValueError):
    def __init__(self, drive_id: str) -> None:
        super().__init__(f"drive '{drive_id}' already exists")


class TimeWentBack(ValueError):
    """A batch that starts at or before the drive's last processed sample (409)."""


@dataclass
class DriveRuntime:
    drive_id: str
    config: DriveConfig
    estimator: DriveEstimator
    last_seq: int | None = None
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)

    @classmethod
    def build(cls, drive_id: str, config: DriveConfig) -> DriveRuntime:
        est = DriveEstimator(config.motor, config.estimator, ambient_c=config.ambient_c)
        return cls(drive_id, config, est)

    def estimate(self) -> Estimate | None:
        est = self.estimator
        t = est.last_time_s
        if t is None:
            return None
        x = est.state
        rise = float(x[2])
        lim = est.thermal_limits(self.config.limits.trip_rise_k)
        current_rms, _ = est.operating_point
        alarm = "ok"
        if rise >= self.config.limits.trip_rise_k:
            alarm = "trip"
        elif rise >= self.config.limits.warning_rise_k:
            alarm = "warning"
        return Estimate(
            drive_id=self.drive_id,
            t=t,
            speed_rad_s=float(x[1]),
            speed_rpm=float(x[1]) * RPM_PER_RAD_S,
            temperature_c=est.ambient_c + rise,
            temperature_rise_k=rise,
            current_a=float(x[0]),
            current_rms_a=current_rms,
            observable=abs(float(x[0])) >= self.config.estimator.observable_current_a,
            limits=Limits(
                continuous_current_a=lim.continuous_current_a,
                short_time_current_60s_a=lim.short_time_current_60s_a,
                short_time_current_600s_a=lim.short_time_current_600s_a,
                time_to_limit_s=finite_or_none(lim.time_to_limit_s),
            ),
            alarm=alarm,
        )

    def apply(self, batch: SampleBatch, every_s: float) -> tuple[list[HistoryRow], dict[str, Any]]:
        """Filter a batch (validated whole first: a bad one changes nothing)."""
        n = len(batch.va)
        t = batch.t0 + batch.dt * np.arange(n)
        last = self.estimator.last_time_s
        if last is not None and t[0] <= last:
            raise TimeWentBack(
                f"t0: {batch.t0!r} s is not after the drive's last sample ({last!r} s)"
            )
        rows = self.estimator.process(t, batch.va, batch.ia, every_s=every_s)
        history = [
            HistoryRow(float(r_t), float(temp), float(th), float(w), float(i), bool(obs))
            for r_t, temp, th, w, i, obs in zip(
                rows.t_s, rows.temperature_c, rows.theta_k, rows.omega_mean_rad_s,
                rows.ia_rms_a, rows.observable, strict=True,
            )
        ]  # fmt: skip
        return history, self.estimator.snapshot()


class Fleet:
    def __init__(self, store: Store, history_resolution_s: float) -> None:
        self._store = store
        self._every = history_resolution_s
        self._drives: dict[str, DriveRuntime] = {}

    def load(self) -> None:
        """Build every stored drive's estimator and resume it from its checkpoint."""
        for rec in self._store.list_drives():
            rt = DriveRuntime.build(rec.id, DriveConfig.model_validate(rec.config))
            cp = self._store.checkpoint(rec.id)
            if cp is not None:
                rt.last_seq = cp[0]
                rt.estimator.restore(cp[1], other_parameters=True)
            self._drives[rec.id] = rt

    def runtime(self, drive_id: str) -> DriveRuntime:
        try:
            return self._drives[drive_id]
        except KeyError:
            raise DriveNotFound(drive_id) from None

    def ids(self) -> list[str]:
        return sorted(self._drives)

    async def create(self, drive_id: str, config: DriveConfig) -> DriveRecord:
        now = time.time()
        rec = DriveRecord(drive_id, config.model_dump(mode="json"), now, now)
        if drive_id in self._drives or not await anyio.to_thread.run_sync(
            self._store.create_drive, rec
        ):
            raise DriveExists(drive_id)
        self._drives[drive_id] = DriveRuntime.build(drive_id, config)
        return rec

    async def reconfigure(self, drive_id: str, config: DriveConfig) -> DriveRecord:
        """New configuration; the thermal memory (state, covariance, time) carries over."""
        rt = self.runtime(drive_id)
        async with rt.lock:
            stored = self._store.get_drive(drive_id)
            if stored is None:
                raise DriveNotFound(drive_id)
            rec = DriveRecord(drive_id, config.model_dump(mode="json"), stored.created_at,
                              time.time())  # fmt: skip
            new = DriveRuntime.build(drive_id, config)
            if config.estimator.states == rt.config.estimator.states:
                new.estimator.restore(rt.estimator.snapshot(), other_parameters=True)
            new.last_seq = rt.last_seq
            await anyio.to_thread.run_sync(self._store.update_drive, rec)
            new.lock = rt.lock
            self._drives[drive_id] = new
            return rec

    async def delete(self, drive_id: str) -> None:
        rt = self.runtime(drive_id)
        async with rt.lock:
            await anyio.to_thread.run_sync(self._store.delete_drive, drive_id)
            self._drives.pop(drive_id, None)

    async def ingest(self, drive_id: str, batch: SampleBatch) -> IngestAck:
        rt = self.runtime(drive_id)
        async with rt.lock:
            if rt.last_seq is not None and batch.seq <= rt.last_seq:
                return IngestAck(drive_id=drive_id, seq=batch.seq, accepted=False,
                                 duplicate=True, estimate=rt.estimate())  # fmt: skip
            rows, snap = await anyio.to_thread.run_sync(rt.apply, batch, self._every)
            await anyio.to_thread.run_sync(
                self._store.commit_batch, drive_id, batch.seq, rows, snap
            )
            rt.last_seq = batch.seq
            return IngestAck(drive_id=drive_id, seq=batch.seq, accepted=True, duplicate=False,
                             estimate=rt.estimate())  # fmt: skip
