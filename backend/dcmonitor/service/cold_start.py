"""When a drive's motor is at ambient, calibrate its cold resistance from the next run.

A cold-resistance error maps one-to-one onto temperature (6 % of Ra0 is 15 K
for ever), and a motor's Ra0 is rarely known to better than 5-10 %. The one
moment its winding temperature is known is a cold start. A drive is taken to
be cold:

- on its first run after it is created (``"new drive"``);
- after a standstill long enough to be at ambient by the model: five
  time constants at rest, ``5 H / k0`` (``"standstill"``; 5.8 h for the
  paper's motor), judged from the gap between the last current and the next;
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

from dcmonitor.estimation.calibration import CalibrationRefused, calibrate_cold_start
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
    _last_current_t: float | None = None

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
        """Arm when the batch's first current follows a standstill of 5 time constants."""
        flowing = np.flatnonzero(np.abs(ia) >= observable_a)
        if flowing.size == 0:
            return
        first = float(t[flowing[0]])
        last = self._last_current_t
        self._last_current_t = float(t[flowing[-1]])
        if self.armed_reason is None and last is not None:
            tau = motor.H / motor.k0
            if first - last >= STANDSTILL_TIME_CONSTANTS * tau:
                self.arm(f"standstill of {(first - last) / 3600.0:.1f} h")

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
            flowing = np.flatnonzero(np.abs(ia) >= settings.observable_current_a)
            if flowing.size == 0:
                return None  # still standing: the motor stays cold
            k = int(flowing[0])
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
        motor warmed meanwhile) and when current last flowed."""
        armed = self.armed_reason if self._first_current_t is None else None
        return {"armed": armed, "last_current_t": self._last_current_t}

    def restore(self, snap: dict[str, Any]) -> None:
        armed = snap.get("armed")
        last = snap.get("last_current_t")
        self.disarm()
        self.armed_reason = str(armed) if armed is not None else None
        self._last_current_t = float(last) if last is not None else None
