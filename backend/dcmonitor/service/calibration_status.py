"""Where a drive's cold-resistance calibration stands, from its stored events alone.

The decision to calibrate needs evidence that the motor is at ambient: an admin's word
(``cold_at_creation`` when the drive is created, ``POST /drives/{id}/cold`` later: a
``cold_declared`` event) or a standstill the service saw of five thermal time constants
(a ``calibration_armed`` event). Without it the first run is not taken for a cold one: a
winding 15-35 K warm reads 6-14 % more resistance, which a calibration would take for
Ra0 and turn into a permanent under-reading of the same 15-35 K. Read from the events in
the order they were recorded (their stamps mix the samples' clock and the server's) and
from the configuration, so that every node of a scale-out answers the same; the
retention keeps these events. Pure.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.cold_start import STANDSTILL_TIME_CONSTANTS
from dcmonitor.service.store.base import CALIBRATION_EVENT_KINDS

State = Literal["calibrated", "armed", "not_calibrated"]
KINDS = CALIBRATION_EVENT_KINDS
#: Two resistances closer than this (relative) are the same configured Ra0.
SAME_RA0 = 1e-9


@dataclass(frozen=True)
class CalibrationStatus:
    """``state`` and why, in words; the factor applied (1) and the Ra0's relative sd (1)
    of the calibration in use; ``t`` (epoch s) of the event that decided the state (None:
    the creation)."""

    state: State
    reason: str
    t: float | None = None
    factor: float | None = None
    ra0_relative_sd: float | None = None


def standstill_h(motor: MotorParameters) -> float:
    """The standstill after which the service takes the motor to be at ambient, h."""
    return STANDSTILL_TIME_CONSTANTS * motor.H / motor.k0 / 3600.0


def _number(d: dict[str, Any], key: str) -> float | None:
    v = d.get(key)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _detail(e: Any) -> dict[str, Any]:
    return e.detail if isinstance(e.detail, dict) else {}


def status(cold_at_creation: bool, motor: MotorParameters,
           events: Iterable[Any]) -> CalibrationStatus:  # fmt: skip
    """The drive's calibration status from its events of ``KINDS`` (objects with ``t``,
    ``kind`` and ``detail``, in the order recorded), its creation flag and its motor."""
    applied = None  # the last calibration applied
    last = None  # the last event that says something
    for e in events:
        if e.kind not in KINDS or (e.kind == "commissioned" and "Ra0" not in
                                   _detail(e).get("changes", {})):  # fmt: skip
            continue
        last = e
        if e.kind == "calibration":
            applied = e
    in_use = None
    if applied is not None:
        ra0 = _number(_detail(applied), "ra0_ohm")
        if ra0 is not None and abs(ra0 - motor.Ra0) <= SAME_RA0 * abs(ra0):
            in_use = applied
    d = _detail(in_use) if in_use is not None else {}
    cal_text = f"calibrated ({d.get('reason', 'cold start')}): {d.get('message', '')}".strip()
    keep = (_number(d, "factor"), _number(d, "ra0_relative_sd"))
    if last is None:
        if cold_at_creation:
            return CalibrationStatus("armed", "declared cold at creation: the first 300 s of "
                                     "running calibrate Ra0")  # fmt: skip
        return CalibrationStatus(
            "not_calibrated",
            "not calibrated — motor may have been warm: no admin's word that it was at "
            f"ambient and no standstill of {standstill_h(motor):.1f} h seen since the drive "
            "was created (declare it cold when it is)",
        )
    ld = _detail(last)
    if last.kind in ("cold_declared", "calibration_armed"):
        why = "declared cold" if last.kind == "cold_declared" else ld.get("reason", "standstill")
        before = f"; in use: {cal_text}" if in_use is not None else ""
        return CalibrationStatus("armed", f"{why}: the next 300 s of running calibrate "
                                 f"Ra0{before}", last.t, *keep)  # fmt: skip
    if in_use is not None:
        refused = (f"; the last attempt was refused: {ld.get('message', '')}"
                   if last.kind == "calibration_refused" else "")  # fmt: skip
        return CalibrationStatus("calibrated", cal_text + refused, in_use.t, *keep)
    if last.kind == "calibration_refused":
        text = f"not calibrated — {ld.get('message', 'refused')}"
        return CalibrationStatus("not_calibrated", text, last.t)
    # A Ra0 the configuration (a commissioning, a PATCH) has set since any calibration.
    how = "from the commissioning" if last.kind == "commissioned" else "as configured"
    since = (
        "set since the last cold calibration" if applied is not None else "no cold calibration yet"
    )
    return CalibrationStatus("not_calibrated", f"not calibrated: Ra0 {motor.Ra0:g} ohm "
                             f"{how}, {since}", last.t)  # fmt: skip
