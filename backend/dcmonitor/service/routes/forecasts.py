"""The whole fleet's duty forecasts at once (the fleet page's column): each drive's time to
warning and trip if its recent duty repeats, and its margin; cached for 30 s."""

from __future__ import annotations

import time
from typing import Any

import anyio.to_thread
from fastapi import APIRouter, Request

from dcmonitor.service.deps import FleetDep, ForecastWindowS, PrincipalDep, StoreDep
from dcmonitor.service.forecast import ForecastCache, duty_forecast, forecast_motor

router = APIRouter(prefix="/api/v1", tags=["readings"])


@router.get("/forecasts")
async def fleet_forecasts(
    p: PrincipalDep,
    fleet: FleetDep,
    store: StoreDep,
    request: Request,
    window_s: ForecastWindowS = 600.0,
) -> list[dict[str, Any]]:
    """Per readable drive with a forecast (two history rows in the window at least):
    ``drive_id``, ``t`` (epoch s), ``window_s``, ``time_to_warning_s`` and
    ``time_to_trip_s`` (s; 0: there already; null: never), ``cycle_peak_c`` (°C; null:
    runaway), ``duty_scale_limit`` and ``duty_margin_pct``, as ``…/forecast`` has them,
    at most 30 s old."""
    cache: ForecastCache = request.app.state.forecasts
    drives = [d for d in fleet.ids() if p.can_read(d)]

    def compute_all() -> list[dict[str, Any]]:
        now = time.time()
        out = []
        for drive_id in drives:

            def one(drive_id: str = drive_id) -> dict[str, Any] | None:
                try:
                    rt = fleet.runtime(drive_id)
                    est = fleet.estimate(drive_id)
                except LookupError:
                    return None
                if est is None:
                    return None
                rows = store.duty(drive_id, est.t - window_s, est.t)
                try:
                    return duty_forecast(forecast_motor(rt.config, est), rt.config.ambient_c,
                                         rt.config.limits, est, rows, window_s,
                                         trajectory=False)  # fmt: skip
                except ValueError:
                    return None

            got = cache.get(drive_id, window_s, now, one)
            if got is not None:
                out.append(got)
        return out

    return await anyio.to_thread.run_sync(compute_all)
