"""One drive's runtime: its estimator, monitors, alarm state and recent samples.

Everything a batch changes lives here and is applied by :meth:`DriveRuntime.apply`
(no I/O); :mod:`dcmonitor.service.ingest` commits what it returns, and
:mod:`dcmonitor.service.checkpoint` turns the runtime into the snapshot committed with
each batch and back.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dcmonitor.estimation.calibration import CALIBRATED_RA0_RELATIVE_SD
from dcmonitor.estimation.cooling import CoolingMonitor
from dcmonitor.estimation.estimator import DriveEstimator, InvalidSamplesError
from dcmonitor.estimation.thermal_refinement import ThermalRefiner
from dcmonitor.physics import thermal
from dcmonitor.service import alarms as alarm_logic
from dcmonitor.service import checkpoint
from dcmonitor.service.batch import Batch
from dcmonitor.service.cold_start import ColdCalibrator, Outcome
from dcmonitor.service.raw_buffer import RawBuffer
from dcmonitor.service.schemas import (
    CoolingState,
    DataQualityState,
    DriveConfig,
    Estimate,
    Limits,
    RefinementState,
    finite_or_none,
)
from dcmonitor.service.store import DataEvent, HistoryRow

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
#: How many recently applied seqs a drive remembers (a retry of any is a duplicate).
APPLIED_MEMORY = 4096
#: Refined thermal parameters replace the filter's once they differ by this much, 1.
REFINE_STEP = 0.01


@dataclass
class DriveRuntime:
    drive_id: str
    config: DriveConfig
    estimator: DriveEstimator
    last_seq: int | None = None
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    alarm_state: dict[str, str] = field(default_factory=dict)  # kind -> ok|warning|trip
    #: Recent batches for the waveform: (estimator snapshot before, t, va, ia).
    recent: list[tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=list
    )
    waveform_s: float = 0.2
    #: Recently applied seqs: a retry of any of them is a duplicate.
    applied: deque[int] = field(default_factory=lambda: deque(maxlen=APPLIED_MEMORY))
    #: How the thermal state began: "new" (a new drive, at ambient), "checkpoint" (restored
    #: after a restart) or "hot" (no usable checkpoint: the conservative hot start).
    start: str = "new"
    #: Restored (or hot-started) and no current since: the temperature is a prediction.
    resumed: bool = False
    #: The cooling-fault detector, fed the history rows (None until built).
    cooling: CoolingMonitor | None = None
    #: Refinement of k0 and H from the observed temperature (None until built).
    refiner: ThermalRefiner | None = None
    #: The cold-start calibration of Ra0 (armed when the motor is at ambient).
    cold: ColdCalibrator = field(default_factory=ColdCalibrator)
    #: Committed raw samples for commissioning from the drive's own data.
    raw: RawBuffer = field(default_factory=lambda: RawBuffer(0.0))
    #: Set by a batch whose cold calibration was applied: the store's record must follow.
    config_changed: bool = False
    #: Mean armature current over the last ~1 s of samples, A (None until a batch).
    mean_current_a: float | None = None
    #: The Ra0 (ohm) the last applied calibration replaced: a checkpoint whose record still
    #: holds it missed the record update; any other record Ra0 is an admin's choice.
    ra0_replaced: float | None = None
    #: The creation time of the drive record it runs for, epoch s: which drive of that id
    #: it is (one deleted and created anew is another). None outside a fleet.
    created_at: float | None = None

    def is_duplicate(self, seq: int) -> bool:
        if self.last_seq is None:
            return False
        if seq == self.last_seq or seq in self.applied:
            return True
        # After a restart only the last seq is known: older ones count as applied.
        return seq < self.last_seq and not self.applied

    def mark_applied(self, seq: int) -> None:
        self.last_seq = seq
        self.applied.append(seq)

    def save(self) -> tuple[Any, ...]:
        """What :meth:`restore` needs to undo a batch (the calibrator copied once: its
        window's snapshot is the dearest part of a checkpoint)."""
        return (checkpoint.compose(self, cold=False), list(self.recent), self.resumed,
                self.config, self.estimator, self.cold.copy())  # fmt: skip

    def restore(self, saved: tuple[Any, ...]) -> None:
        """Back to :meth:`save`'s state (a batch failed: its calibration is undone too)."""
        self.config, self.estimator = saved[3], saved[4]
        self.follow_motor()  # a calibration in the failed batch is undone
        checkpoint.resume(self, saved[0])
        self.cold = saved[5]  # its window in progress too: a failed batch cancels nothing
        self.recent = saved[1]
        self.resumed = saved[2]
        self.config_changed = False

    def recalibrate(self, outcome: Outcome) -> None:
        """Use a cold calibration's Ra0, keeping the thermal memory: the resistance the
        filter reads stays, ``Ra0 (1 + alpha theta)``, so the rise is restated for it."""
        assert outcome.ra0_ohm is not None and outcome.ratio is not None
        cfg = self.config
        motor = cfg.motor.model_copy(update={"Ra0": outcome.ra0_ohm})
        sd = outcome.ra0_relative_sd
        settings = cfg.estimator.model_copy(
            update={"ra0_relative_sd": CALIBRATED_RA0_RELATIVE_SD if sd is None else sd}
        )
        alpha = cfg.motor.at_ambient(self.estimator.ambient_c).alpha
        snap = self.estimator.snapshot()
        theta = float(snap["x"][2])
        if alpha > 0.0:
            snap["x"][2] = ((1.0 + alpha * theta) / outcome.ratio - 1.0) / alpha
        est = DriveEstimator(motor, settings, ambient_c=self.estimator.ambient_c)
        est.restore(snap, other_parameters=True)
        self.estimator = est
        self.ra0_replaced = cfg.motor.Ra0
        self.config = cfg.model_copy(update={"motor": motor, "estimator": settings})
        # Their rises were read with the old Ra0: they learn the motor anew from here.
        self.follow_motor(restart_cooling=True)
        self.config_changed = True

    def follow_motor(self, restart_cooling: bool = False) -> None:
        """The cooling monitor and the refiner take the configured motor (at the ambient);
        the refiner forgets what it learnt for another."""
        motor = self.config.motor.at_ambient(self.config.ambient_c)
        if self.cooling is not None:
            self.cooling.set_motor(motor)
            if restart_cooling:
                self.cooling.restart()
        if self.refiner is not None:
            self.refiner.set_motor(motor)

    def apply_refinement(self) -> None:
        """With ``refine_thermal``: the filter runs on the refined ``k0`` and ``H`` once they
        differ from the ones in use by more than ``REFINE_STEP`` (its state carries over)."""
        if self.refiner is None or not self.config.refine_thermal:
            return
        r = self.refiner.result
        used = self.estimator.motor
        if abs(r.k0 / used.k0 - 1.0) < REFINE_STEP and abs(r.H / used.H - 1.0) < REFINE_STEP:
            return
        motor = self.config.motor.model_copy(update={"k0": r.k0, "H": r.H})
        est = DriveEstimator(motor, self.config.estimator, ambient_c=self.estimator.ambient_c)
        est.restore(self.estimator.snapshot(), other_parameters=True)
        self.estimator = est

    def refinement_state(self) -> RefinementState | None:
        if self.refiner is None:
            return None
        r = self.refiner.result
        used = self.estimator.motor
        applied = self.config.refine_thermal and (used.k0, used.H) != (
            self.config.motor.k0,
            self.config.motor.H,
        )
        return RefinementState(k0_w_per_k=r.k0, h_j_per_k=r.H, k0_drift_pct=r.k0_drift_pct,
                               h_drift_pct=r.H_drift_pct, evidence_blocks=r.evidence_blocks,
                               applied=applied, k0_in_use_w_per_k=used.k0,
                               h_in_use_j_per_k=used.H)  # fmt: skip

    @classmethod
    def build(cls, drive_id: str, config: DriveConfig, hot_rise_k: float | None = None
              ) -> DriveRuntime:  # fmt: skip
        """A fresh estimator, at ambient or (unknown history) ``hot_rise_k`` above it."""
        est = DriveEstimator(config.motor, config.estimator, ambient_c=config.ambient_c,
                             initial_rise_k=hot_rise_k or 0.0)  # fmt: skip
        rt = cls(drive_id, config, est)
        rt.cooling = CoolingMonitor(config.motor.at_ambient(config.ambient_c))
        rt.refiner = ThermalRefiner(config.motor.at_ambient(config.ambient_c))
        if hot_rise_k is not None:
            rt.start, rt.resumed = "hot", True
        return rt

    def estimate(self) -> Estimate | None:
        est = self.estimator
        t = est.last_time_s
        if t is None:
            return None
        x = est.state
        rise = float(x[2])
        trip = self.config.limits.trip_rise_k
        lim = est.thermal_limits(trip)
        above = rise - trip if rise > trip else None
        cooling = (thermal.cooling_time_s(est.thermal_motor, rise, trip, 0.0)
                   if above is not None else None)  # fmt: skip
        current_rms, _ = est.operating_point
        dq = est.data_quality
        held = est.held
        quality = DataQualityState(plausible=dq.plausible, reason=dq.reason,
                                   checks=dq.check_names, since=dq.since_s,
                                   flagged_at=dq.flagged_at_s, held=held)  # fmt: skip
        return Estimate(
            drive_id=self.drive_id,
            t=t,
            speed_rad_s=float(x[1]),
            speed_rpm=float(x[1]) * RPM_PER_RAD_S,
            temperature_c=est.ambient_c + rise,
            temperature_rise_k=rise,
            # Temperature is state 2 whatever the model order; a variance is >= 0 but for
            # rounding.
            temperature_sd_k=est.temperature_sd_k,
            current_a=float(x[0]),
            current_rms_a=current_rms,
            current_mean_a=self.mean_current_a,
            # Over the last ~1 s, not at the last sample: in discontinuous conduction the
            # current is zero between pulses while the drive is loaded.
            observable=not self.resumed
            and not held
            and current_rms >= self.config.estimator.observable_current_a,
            limits=Limits(
                continuous_current_a=lim.continuous_current_a,
                short_time_current_60s_a=lim.short_time_current_60s_a,
                short_time_current_600s_a=lim.short_time_current_600s_a,
                time_to_limit_s=finite_or_none(lim.time_to_limit_s),
                above_trip_k=above,
                cooling_time_s=None if cooling is None else finite_or_none(cooling),
            ),
            alarm=alarm_logic.worst(self.alarm_state),
            start=self.start,
            resumed=self.resumed,
            data_quality=quality,
            cooling=self._cooling_state(),
            refinement=self.refinement_state(),
        )

    def _cooling_state(self) -> CoolingState:
        if self.cooling is None:
            return CoolingState()
        st = self.cooling.status
        return CoolingState(
            alarm=st.alarm,
            residual_k=finite_or_none(st.residual_k),
            threshold_k=finite_or_none(st.threshold_k),
            since=st.since_s,
        )

    def apply(
        self, batch: Batch, every_s: float, before: dict[str, Any]
    ) -> tuple[list[HistoryRow], dict[str, Any], list[DataEvent]]:
        """Filter a batch (validated whole first: a bad one changes nothing).

        ``before`` is the estimator's snapshot before the batch (kept for the waveform).
        Returns the history rows, the checkpoint and the data-quality events (a flag raised
        or cleared during the batch).
        """
        t, va, ia = batch.times(), batch.va, batch.ia
        obs_a = self.config.estimator.observable_current_a
        armed = self.cold.note_standstill(t, ia, self.config.motor, obs_a)
        plausible_before = self.estimator.data_quality.plausible
        episodes_before = self.estimator.counters.episodes
        ended_before = self.estimator.last_implausible_episode
        rows = self.estimator.process(t, va, ia, every_s=every_s, sample_interval_s=batch.dt)
        current, speed = self.estimator.operating_point
        if not (self.estimator.state_finite and math.isfinite(current)):
            raise InvalidSamplesError("va, ia: the samples drive the estimate out of range")
        if current >= self.config.estimator.observable_current_a:
            self.resumed = False  # current flows again: observed, no longer a prediction
        self._keep_recent(before, t, va, ia)
        last_s = ia[-max(1, round(1.0 / batch.dt)) :]  # the last ~1 s of interval means
        self.mean_current_a = float(last_s.sum()) / last_s.size  # np.mean's, bit for bit
        # Observed: the interval's RMS current reached the threshold, as for the estimate
        # (in discontinuous conduction most samples of a loaded drive have no current).
        # Held for data quality, the temperature is a prediction too.
        obs_a = self.config.estimator.observable_current_a
        sd = rows.temperature_sd_k
        history = [
            HistoryRow(r_t, temp, th, w, i, i >= obs_a and held < 0.5, s, f)
            for r_t, temp, th, w, i, s, f, held in zip(
                rows.t_s.tolist(), rows.temperature_c.tolist(), rows.theta_k.tolist(),
                rows.omega_mean_rad_s.tolist(), rows.ia_rms_a.tolist(), sd.tolist(),
                rows.flagged_fraction.tolist(), rows.held_fraction.tolist(), strict=True,
            )
        ]  # fmt: skip
        events = self._quality_events(plausible_before, episodes_before, ended_before)
        if self.cooling is not None:
            self.cooling.update(rows)
        if self.refiner is not None:
            self.refiner.update(rows, suspect=self.cooling is not None and self.cooling.suspect)
            self.apply_refinement()
        if armed is not None:  # evidence of a cold motor: the status shows it armed
            events.append(DataEvent(float(t[0]), "calibration_armed", {"reason": armed}))
        events += self._calibrate(t, va, ia)
        return history, checkpoint.compose(self), events

    def _calibrate(self, t: np.ndarray, va: np.ndarray, ia: np.ndarray) -> list[DataEvent]:
        """Feed the cold calibrator; a ``calibration`` event (applied) or a
        ``calibration_refused`` one (recorded, never applied) when its window is done."""
        cfg = self.config
        outcome = self.cold.feed(t, va, ia, cfg.motor, cfg.estimator, cfg.ambient_c)
        if outcome is None:
            return []
        detail = {"reason": outcome.reason, "factor": outcome.ratio,
                  "message": outcome.message, "ra0_before_ohm": cfg.motor.Ra0,
                  "ra0_ohm": outcome.ra0_ohm,
                  "ra0_relative_sd": outcome.ra0_relative_sd}  # fmt: skip
        if outcome.applied:
            self.recalibrate(outcome)
            return [DataEvent(float(t[-1]), "calibration", detail)]
        return [DataEvent(float(t[-1]), "calibration_refused", detail)]

    def _quality_events(
        self, plausible_before: bool, episodes_before: int, ended_before: Any
    ) -> list[DataEvent]:
        """``data_implausible`` when a flag was raised during the batch, ``data_plausible``
        when one cleared (both, in order, for an episode that began and ended in it)."""
        est = self.estimator
        now = est.data_quality
        began = est.counters.episodes - episodes_before
        ended = est.last_implausible_episode
        out: list[DataEvent] = []

        def start(since: float | None, at: float | None, checks: list[str],
                  reason: str | None) -> None:  # fmt: skip
            out.append(DataEvent(at if at is not None else 0.0, "data_implausible", {
                "reason": reason, "checks": checks, "since": since, "flagged_at": at}))  # fmt: skip

        if ended is not None and ended != ended_before:  # an episode ended in this batch
            if plausible_before:  # and began in it
                start(ended.since_s, ended.flagged_at_s, ended.check_names, ended.reason)
            out.append(DataEvent(ended.ended_at_s, "data_plausible", {
                "reason": ended.reason, "checks": ended.check_names, "since": ended.since_s,
                "flagged_at": ended.flagged_at_s,
                "duration_s": ended.ended_at_s - ended.since_s}))  # fmt: skip
        if not now.plausible and (plausible_before or began > 0):
            start(now.since_s, now.flagged_at_s, now.check_names, now.reason)
        return out

    def _keep_recent(self, before: dict[str, Any], t: np.ndarray, va: np.ndarray,
                     ia: np.ndarray) -> None:  # fmt: skip
        self.recent.append((before, t, va, ia))
        # Keep the fewest newest batches that still cover the waveform window.
        while len(self.recent) > 1 and self.recent[-1][1][-1] - self.recent[1][1][0] >= (
            self.waveform_s
        ):
            self.recent.pop(0)

    def waveform(self, recent: list[Any] | None = None) -> dict[str, Any]:
        """Last ``waveform_s`` of raw va, ia and the filter's ia_hat (replayed from a snapshot)."""
        recent = self.recent if recent is None else recent
        if not recent:
            return {"t": [], "va": [], "ia": [], "ia_hat": []}
        snap = recent[0][0]
        t = np.concatenate([r[1] for r in recent])
        va = np.concatenate([r[2] for r in recent])
        ia = np.concatenate([r[3] for r in recent])
        scratch = DriveEstimator(self.config.motor, self.config.estimator, self.config.ambient_c)
        scratch.restore(snap, other_parameters=True)
        ia_hat = scratch.process(t, va, ia).ia_hat_a
        keep = t > t[-1] - self.waveform_s
        return {"t": t[keep].tolist(), "va": va[keep].tolist(), "ia": ia[keep].tolist(),
                "ia_hat": ia_hat[keep].tolist()}  # fmt: skip
