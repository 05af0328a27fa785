"""When a drive's motor is at ambient, calibrate its cold resistance from the next run.

A cold-resistance error maps one-to-one onto temperature (6 % of Ra0 is 15 K
for ever), and a motor's Ra0 is rarely known to better than 5-10 %. The one
moment its winding temperature is known is a cold start. A drive is taken to
be cold:

- on its first run after it is created (``"new drive"``);
- after a standstill long enough to be at ambient by the model: five
  time constants at rest, ``5 H / k0`` (``"standstill"``; 5.8 h for the
  paper's motor), counted over samples actually received without current
  (a 100 ms mean below the observability threshold): a gap in the data is
  not a standstill, it is unknown, and restarts the count;
- when an admin says so (``"declared cold"``).

Armed, the calibrator keeps the samples of the next ``window_s`` of running
(from the first current) and hands them to
:func:`dcmonitor.estimation.calibration.calibrate_cold_start`. A factor
within ``MAX_CORRECTION`` is applied by the caller; one outside it is
refused and recorded, never applied (not a cold motor, or not this motor).
Pure: no I/O; the fleet records the outcome as an event and reconfigures.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcmonitor.estimation.calibration import (
    CURRENT_MEAN_S,
    CalibrationRefused,
    calibrate_cold_start,
    current_flow_span,
    current_flows,
)
from dcmonitor.estimation.estimator import InvalidSamplesError
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]

#: Standstill, in thermal time constants at rest, after which the motor is at ambient.
STANDSTILL_TIME_CONSTANTS = 5.0
#: Running the calibration reads, s (see ``calibrate_cold_start``).
WINDOW_S = 300.0


@dataclass(frozen=True)
class Outcome:
    """What a calibration attempt gave: ``ratio`` (Ra0 found / configured, 1) when it ran,
    ``applied`` whether the caller should use it, and the reason in words."""

    reason: str  # why the motor was taken to be cold
    ratio: float | None
    applied: bool
    message: str
    ra0_ohm: float | None  # the calibrated Ra0 when applied, ohm


@dataclass
class ColdCalibrator:
    """One drive's cold-start calibration: armed by :meth:`arm`, fed every batch."""

    armed_reason: str | None = None
    window_s: float = WINDOW_S
    _t: list[FloatArray] = field(default_factory=list)
    _va: list[FloatArray] = field(default_factory=list)
    _ia: list[FloatArray] = field(default_factory=list)
    _first_current_t: float | None = None
    #: Standstill seen so far (s of received samples without current), and where the
    #: last batch ended (s): a later batch that does not follow on restarts the count.
    _standstill_s: float = 0.0
    _end_t: float | None = None

    def copy(self) -> ColdCalibrator:
        """An independent copy (a failed batch goes back to it, window included)."""
        return ColdCalibrator(self.armed_reason, self.window_s, list(self._t), list(self._va),
                              list(self._ia), self._first_current_t, self._standstill_s,
                              self._end_t)  # fmt: skip

    def arm(self, reason: str) -> None:
        """The motor is at ambient now: calibrate from the next run."""
        self.armed_reason = reason
        self._t, self._va, self._ia = [], [], []
        self._first_current_t = None

    def disarm(self) -> None:
        self.armed_reason = None
        self._t, self._va, self._ia = [], [], []
        self._first_current_t = None

    def note_standstill(self, t: FloatArray, ia: FloatArray, motor: MotorParameters,
                        observable_a: float) -> None:  # fmt: skip
        """Count the batch's standstill; arm when current follows ``5 H/k0`` of it."""
        if t.size == 0:
            return
        dt = float(t[1] - t[0]) if t.size > 1 else 0.0
        follows = self._end_t is not None and float(t[0]) - self._end_t <= max(2.0 * dt, 1.0)
        if not follows:
            self._standstill_s = 0.0  # no data in between: what the motor did is unknown
        on = current_flow_span(t, ia, observable_a, dt or None)
        start = self._end_t if follows and self._end_t is not None else float(t[0])
        self._end_t = float(t[-1])
        if on is None:
            self._standstill_s += float(t[-1]) - start
            return
        still = self._standstill_s + float(t[on[0]]) - start
        if self.armed_reason is None and still >= STANDSTILL_TIME_CONSTANTS * motor.H / motor.k0:
            self.arm(f"standstill of {still / 3600.0:.1f} h")
        self._standstill_s = float(t[-1]) - float(t[on[1]])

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
        if self.armed_reason is None:
            return None
        if self._first_current_t is None:
            dt = float(t[1] - t[0]) if t.size > 1 else 0.0
            on = np.flatnonzero(current_flows(t, ia, settings.observable_current_a, dt or None))
            if on.size == 0:
                return None  # still standing: the motor stays cold
            # From where the first 100 ms window with current begins.
            k = max(0, int(on[0]) - max(1, round(CURRENT_MEAN_S / dt))) if dt > 0 else 0
            t, va, ia = t[k:], va[k:], ia[k:]
            self._first_current_t = float(t[0])
        self._t.append(t)
        self._va.append(va)
        self._ia.append(ia)
        span = float(t[-1]) - self._first_current_t
        if span < self.window_s:
            return None
        reason = self.armed_reason
        ts, vs, cs = (np.concatenate(x) for x in (self._t, self._va, self._ia))
        self.disarm()
        try:
            cal = calibrate_cold_start(motor, settings, ts, vs, cs, ambient_c=ambient_c,
                                       window_s=self.window_s)  # fmt: skip
        except CalibrationRefused as e:
            return Outcome(reason, e.ratio, False, str(e), None)
        except InvalidSamplesError as e:  # too little running: the motor warmed meanwhile
            return Outcome(reason, None, False, str(e), None)
        return Outcome(reason, cal.ratio, True,
                       f"Ra0 x {cal.ratio:.4f} from {cal.rows_used} s of running",
                       cal.motor.Ra0)  # fmt: skip

    def snapshot(self) -> dict[str, Any]:
        """What survives a restart: whether armed (a window in progress is dropped, the
        motor warmed meanwhile) and the standstill counted so far."""
        armed = self.armed_reason if self._first_current_t is None else None
        return {"armed": armed, "standstill_s": self._standstill_s, "end_t": self._end_t}

    def restore(self, snap: dict[str, Any]) -> None:
        armed = snap.get("armed")
        end = snap.get("end_t")
        self.disarm()
        self.armed_reason = str(armed) if armed is not None else None
        self._standstill_s = float(snap.get("standstill_s") or 0.0)
        self._end_t = float(end) if end is not None else None
