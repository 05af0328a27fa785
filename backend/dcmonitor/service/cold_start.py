"""When a drive's motor is at ambient, calibrate its cold resistance from the next run.

A cold-resistance error maps one-to-one onto temperature (6 % of Ra0 is 15 K
for ever), and a motor's Ra0 is rarely known to better than 5-10 %. The one
moment its winding temperature is known is a cold start. A drive is taken to
be cold only on evidence (``calibration_status`` says where a drive stands):

- on its first run after it is created, if the admin created it saying so
  (``cold_at_creation``; ``"new drive"``): nothing in the first minutes of
  ``va`` and ``ia`` tells a warm winding from a higher Ra0;
- after a standstill long enough to be at ambient by the model: five
  time constants at rest, ``5 H / k0`` (``"standstill"``; 5.8 h for the
  paper's motor), counted over samples actually received without current
  (a 100 ms mean below the observability threshold): a gap in the data is
  not a standstill, it is unknown, and restarts the count;
- when an admin says so (``"declared cold"``).

Armed, the calibrator feeds the next ``window_s`` of running (from the first
current) to a :class:`~dcmonitor.estimation.calibration.ColdStartWindow`, batch by
batch, the same calculation as
:func:`~dcmonitor.estimation.calibration.calibrate_cold_start` on the window's
samples. The window's state is small and goes into the checkpoint, so a restart of the
service or a scale-out takeover during it goes on where it was, given the batches
follow on. A gap of more than a second in the samples, or a reconfigured motor, during
the window ends it refused (what the motor did in between is unknown). A factor
within ``REFUSE_SIGMAS`` of the configured Ra0 is applied by the caller; one beyond is
refused and recorded, never applied (not a cold motor, or not this motor).
Pure: no I/O; the fleet records the outcome as an event and reconfigures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcmonitor.estimation.calibration import (
    CalibrationRefused,
    ColdStartWindow,
    cold_start_index,
    current_flow_span,
)
from dcmonitor.estimation.estimator import InvalidSamplesError
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]

#: Standstill, in thermal time constants at rest, after which the motor is at ambient.
STANDSTILL_TIME_CONSTANTS = 5.0
#: Running the calibration reads, s (see ``calibrate_cold_start``).
WINDOW_S = 300.0
#: A batch that starts later than this after the previous one's end (or two sample
#: intervals, if more) ends a window in progress, s.
GAP_S = 1.0


@dataclass(frozen=True)
class Outcome:
    """What a calibration attempt gave: ``ratio`` (Ra0 found / configured, 1) when it ran,
    ``applied`` whether the caller should use it, and the reason in words."""

    reason: str  # why the motor was taken to be cold
    ratio: float | None
    applied: bool
    message: str
    ra0_ohm: float | None  # the calibrated Ra0 when applied, ohm
    ra0_relative_sd: float | None = None  # its relative standard uncertainty when applied, 1


@dataclass
class ColdCalibrator:
    """One drive's cold-start calibration: armed by :meth:`arm`, fed every batch."""

    armed_reason: str | None = None
    window_s: float = WINDOW_S
    #: The window in progress, from the first current after the arm (None before).
    _window: ColdStartWindow | None = None
    #: Standstill seen so far (s of received samples without current), and where the
    #: last batch ended (s): a later batch that does not follow on restarts the count.
    _standstill_s: float = 0.0
    _end_t: float | None = None
    #: A copy's window as its motor, settings and snapshot, rebuilt when first used (a
    #: copy is taken before every batch and used only if the batch fails).
    _saved: tuple[MotorParameters, EstimatorSettings, dict[str, Any]] | None = None

    def copy(self) -> ColdCalibrator:
        """An independent copy (a failed batch goes back to it, window included)."""
        c = ColdCalibrator(self.armed_reason, self.window_s, None, self._standstill_s,
                           self._end_t, self._saved)  # fmt: skip
        w = self._window
        if w is not None:
            c._saved = (w.motor, w.settings, w.snapshot())
        return c

    def _live(self) -> ColdStartWindow | None:
        """The window in progress (a copy's rebuilt now)."""
        if self._saved is not None:
            motor, settings, snap = self._saved
            self._window, self._saved = ColdStartWindow.restore(motor, settings, snap), None
        return self._window

    @property
    def running(self) -> bool:
        """Whether a window is in progress (the drive has run since the arm)."""
        return self._window is not None or self._saved is not None

    def arm(self, reason: str) -> None:
        """The motor is at ambient now: calibrate from the next run."""
        self.armed_reason = reason
        self._window, self._saved = None, None

    def disarm(self) -> None:
        self.armed_reason = None
        self._window, self._saved = None, None

    def note_standstill(self, t: FloatArray, ia: FloatArray, motor: MotorParameters,
                        observable_a: float) -> str | None:  # fmt: skip
        """Count the batch's standstill; arm when current follows ``5 H/k0`` of it, and
        return the reason then (None: not armed by this batch)."""
        if t.size == 0:
            return None
        dt = float(t[1] - t[0]) if t.size > 1 else 0.0
        follows = self._end_t is not None and float(t[0]) - self._end_t <= max(2.0 * dt, 1.0)
        if not follows:
            self._standstill_s = 0.0  # no data in between: what the motor did is unknown
        on = current_flow_span(t, ia, observable_a, dt or None)
        start = self._end_t if follows and self._end_t is not None else float(t[0])
        self._end_t = float(t[-1])
        if on is None:
            self._standstill_s += float(t[-1]) - start
            return None
        still = self._standstill_s + float(t[on[0]]) - start
        armed = None
        if self.armed_reason is None and still >= STANDSTILL_TIME_CONSTANTS * motor.H / motor.k0:
            armed = f"standstill of {still / 3600.0:.1f} h"
            self.arm(armed)
        self._standstill_s = float(t[-1]) - float(t[on[1]])
        return armed

    def feed(
        self,
        t: FloatArray,
        va: FloatArray,
        ia: FloatArray,
        motor: MotorParameters,
        settings: EstimatorSettings,
        ambient_c: float,
    ) -> Outcome | None:
        """Take a batch; the outcome once the window is complete (then disarmed)."""
        reason = self.armed_reason
        if reason is None or t.size == 0:
            return None
        dt = float(t[1] - t[0]) if t.size > 1 else 0.0
        w = self._live()
        if w is None:
            k = cold_start_index(t, ia, settings, dt or None)
            if k is None:
                return None  # still standing: the motor stays cold
            w = ColdStartWindow(motor, settings, float(t[k]), ambient_c=ambient_c,
                                window_s=self.window_s)  # fmt: skip
            self._window = w
            t, va, ia = t[k:], va[k:], ia[k:]
        elif (w.motor, w.settings, w.ambient_c) != (motor, settings, ambient_c):
            self.disarm()
            return Outcome(reason, None, False, "the drive was reconfigured during the "
                           "calibration window; not calibrated", None)  # fmt: skip
        elif w.last_t_s is not None and float(t[0]) - w.last_t_s > max(2.0 * dt, GAP_S):
            self.disarm()
            gap = float(t[0]) - w.last_t_s
            return Outcome(reason, None, False, f"a gap of {gap:.1f} s in the samples during "
                           "the calibration window; not calibrated", None)  # fmt: skip
        if not w.feed(t, va, ia, dt or None):
            return None
        self.disarm()
        try:
            cal = w.result()
        except CalibrationRefused as e:
            return Outcome(reason, e.ratio, False, str(e), None)
        except InvalidSamplesError as e:  # too little running: the motor warmed meanwhile
            return Outcome(reason, None, False, str(e), None)
        return Outcome(reason, cal.ratio, True,
                       f"Ra0 x {cal.ratio:.4f} (+-{cal.ra0_relative_sd:.1%}) from "
                       f"{cal.rows_used} s of running; the window read x {cal.reading_ratio:.4f} "
                       f"+-{cal.reading_sd:.1%}", cal.motor.Ra0, cal.ra0_relative_sd)  # fmt: skip

    def snapshot(self) -> dict[str, Any]:
        """What survives a restart: whether armed, the window in progress, and the
        standstill counted so far."""
        w = self._window
        window = self._saved[2] if self._saved is not None else None if w is None else w.snapshot()
        return {"armed": self.armed_reason, "standstill_s": self._standstill_s,
                "end_t": self._end_t, "window": window}  # fmt: skip

    def restore(self, snap: dict[str, Any], motor: MotorParameters | None = None,
                settings: EstimatorSettings | None = None) -> None:  # fmt: skip
        """Back to a :meth:`snapshot`. Its window goes on with ``motor`` and ``settings``
        (the drive's); without them, or if the window was of another motor (a checkpoint
        of before a reconfiguration), or of a snapshot written before windows were kept
        (armed, with current since), the arm is dropped: the motor may have warmed."""
        armed, end, window = snap.get("armed"), snap.get("end_t"), snap.get("window")
        self.disarm()
        self._standstill_s = float(snap.get("standstill_s") or 0.0)
        self._end_t = float(end) if end is not None else None
        if armed is None:
            return
        if "window" not in snap:  # an older checkpoint: armed only if no window had begun
            self.armed_reason = str(armed)
            return
        if window is not None:
            if motor is None or settings is None:
                return
            try:
                self._window = ColdStartWindow.restore(motor, settings, window)
            except (ValueError, KeyError, TypeError):
                return
        self.armed_reason = str(armed)
