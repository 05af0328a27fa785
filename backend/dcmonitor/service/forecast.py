"""The duty-cycle forecast of a drive: its recent duty (history rows) repeated from its
present estimate (``physics/duty.py`` does the thermal model; this gathers the inputs)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcmonitor.physics.duty import DutyProfile, forecast
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.schemas import DriveConfig, Estimate, ThermalLimitsConfig, finite_or_none

FloatArray = NDArray[np.float64]

#: Segments the duty is averaged into, s (the thermal time constants are ~1 h).
SEGMENT_S = 10.0


def forecast_motor(config: DriveConfig, est: Estimate) -> MotorParameters:
    """The motor the estimate's limits were computed with, from the drive's configuration
    and the estimate (which any process of a sharded service has): the configured motor at
    the drive's ambient, with the k0 and H the estimate says are in use once refinement is
    applied."""
    ref = est.refinement
    motor = config.motor
    if ref is not None and ref.applied and ref.k0_in_use_w_per_k and ref.h_in_use_j_per_k:
        motor = motor.model_copy(update={"k0": ref.k0_in_use_w_per_k, "H": ref.h_in_use_j_per_k})
    return motor.at_ambient(config.ambient_c)


def duty_forecast(motor: MotorParameters, ambient_c: float, limits: ThermalLimitsConfig,
                  est: Estimate, rows: tuple[FloatArray, FloatArray, FloatArray],
                  window_s: float, trajectory: bool = True) -> dict[str, Any]:  # fmt: skip
    """The forecast's JSON (``DutyForecast``'s fields, temperatures in °C too, ``null``
    for never and for a runaway's steady state) from the history ``rows`` of the window
    (``Store.duty``: t epoch s, RMS current A, speed rad/s); without the projected
    ``trajectory`` if not asked for. ``ValueError`` with fewer than 2 rows."""
    t, i, w = rows
    if t.size < 2:
        raise ValueError(f"window_s: fewer than 2 history rows in the last {window_s:g} s")
    duty = DutyProfile.from_samples(t, i, w, SEGMENT_S)
    f = forecast(motor, duty, est.temperature_rise_k, limits.warning_rise_k, limits.trip_rise_k,
                 max_points=600 if trajectory else 0)  # fmt: skip
    scale = f.duty_scale_limit
    return {
        "drive_id": est.drive_id, "t": est.t, "window_s": window_s,
        "duty_start": float(t[0]), "duty_end": float(t[-1]), "period_s": f.period_s,
        "rows": int(t.size), "temperature_c": est.temperature_c,
        "rise_k": est.temperature_rise_k, "warning_rise_k": limits.warning_rise_k,
        "trip_rise_k": limits.trip_rise_k,
        "cycle_peak_c": finite_or_none(ambient_c + f.cycle_peak_rise_k),
        "cycle_min_c": finite_or_none(ambient_c + f.cycle_min_rise_k),
        "cycle_peak_rise_k": finite_or_none(f.cycle_peak_rise_k),
        "cycle_min_rise_k": finite_or_none(f.cycle_min_rise_k),
        "time_to_warning_s": finite_or_none(f.time_to_warning_s),
        "time_to_trip_s": finite_or_none(f.time_to_trip_s),
        "duty_scale_limit": scale,
        "duty_margin_pct": 100.0 * (scale - 1.0),
    } | ({"trajectory": {"t": (est.t + f.t_s).tolist(),
                         "temperature_c": (ambient_c + f.rise_k).tolist()}}
         if trajectory else {})  # fmt: skip


#: A fleet's forecasts are computed again after this long, s (the duty moves slowly).
FLEET_CACHE_S = 30.0
#: The summary fields of :func:`duty_forecast` a fleet listing carries.
SUMMARY = ("t", "window_s", "time_to_warning_s", "time_to_trip_s", "cycle_peak_c",
           "duty_scale_limit", "duty_margin_pct")  # fmt: skip


class ForecastCache:
    """Each drive's forecast summary for one window, kept ``FLEET_CACHE_S``: the fleet
    page asks for all drives at once, and a forecast costs milliseconds."""

    def __init__(self) -> None:
        self._kept: dict[tuple[str, float], tuple[float, dict[str, Any] | None]] = {}

    def get(self, drive_id: str, window_s: float, now: float,
            compute: Callable[[], dict[str, Any] | None]) -> dict[str, Any] | None:  # fmt: skip
        hit = self._kept.get((drive_id, window_s))
        if hit is not None and now - hit[0] < FLEET_CACHE_S:
            return hit[1]
        got = compute()
        summary = None if got is None else {k: got[k] for k in SUMMARY} | {"drive_id": drive_id}
        if len(self._kept) > 100_000:
            self._kept.clear()
        self._kept[(drive_id, window_s)] = (now, summary)
        return summary
