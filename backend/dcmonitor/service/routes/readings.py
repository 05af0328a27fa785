"""Readings: the present estimate and the downsampled history of a drive."""

from __future__ import annotations

import math
import time
from datetime import datetime
from typing import Annotated, Any, Literal

import anyio.to_thread
from fastapi import APIRouter, HTTPException, Query, Response

from dcmonitor.service.deps import FleetDep, ForecastWindowS, ReadableDriveDep, StoreDep
from dcmonitor.service.forecast import duty_forecast, forecast_motor
from dcmonitor.service.history import to_csv, with_limits
from dcmonitor.service.schemas import Estimate
from dcmonitor.service.store import StoreError

router = APIRouter(prefix="/api/v1/drives/{drive_id}", tags=["readings"])


@router.get("/estimate")
async def get_estimate(drive: ReadableDriveDep, fleet: FleetDep) -> Estimate:
    est = await fleet.latest_estimate(drive.drive_id)
    if est is None:
        raise HTTPException(404, f"drive '{drive.drive_id}' has no samples yet")
    return est


@router.get("/forecast")
async def get_forecast(
    drive: ReadableDriveDep,
    fleet: FleetDep,
    store: StoreDep,
    window_s: ForecastWindowS = 600.0,
) -> dict[str, Any]:
    """If the duty of the last ``window_s`` repeats: the temperature the motor settles at
    (the cyclic steady state's peak and low, °C and K), the time to warning and to trip
    (s; null: never; 0: there already), how far the duty's currents may be scaled and stay
    under trip (``duty_scale_limit``, 1.12: +12 %; ``duty_margin_pct``), and the projected
    temperature (``trajectory``: epoch s, °C) from the present estimate."""
    est = await fleet.latest_estimate(drive.drive_id)
    if est is None:
        raise HTTPException(404, f"drive '{drive.drive_id}' has no samples yet")
    rows = await anyio.to_thread.run_sync(store.duty, drive.drive_id, est.t - window_s,
                                          est.t)  # fmt: skip
    cfg = drive.config
    try:
        return await anyio.to_thread.run_sync(duty_forecast, forecast_motor(cfg, est),
                                              cfg.ambient_c, cfg.limits, est, rows,
                                              window_s)  # fmt: skip
    except ValueError as e:
        raise HTTPException(404, f"drive '{drive.drive_id}': {e}") from None


@router.get("/waveform")
async def get_waveform(drive: ReadableDriveDep, fleet: FleetDep) -> dict[str, Any]:
    """The last ~200 ms of raw ``va`` (V), ``ia`` (A) and the filter's ``ia_hat`` (A), ``t`` (s)."""
    return {"drive_id": drive.drive_id, **await fleet.waveform(drive.drive_id)}


def _epoch(name: str, value: str | None, default: float) -> float:
    if value is None:
        return default
    try:
        return float(value)
    except ValueError:
        pass
    try:
        dt = datetime.fromisoformat(value)
    except ValueError:
        raise HTTPException(422, f"{name}: not epoch seconds or ISO 8601 ({value!r})") from None
    if dt.tzinfo is None:
        raise HTTPException(422, f"{name}: ISO 8601 time needs a time zone ({value!r})")
    return dt.timestamp()


@router.get("/history", response_model=None)
async def get_history(
    drive: ReadableDriveDep,
    store: StoreDep,
    start: Annotated[
        str | None, Query(description="epoch s or ISO 8601; default end - 1 h")
    ] = None,
    end: Annotated[str | None, Query(description="epoch s or ISO 8601; default now")] = None,
    max_points: Annotated[int, Query(ge=1, le=10_000)] = 1000,
    format: Annotated[Literal["json", "csv"], Query()] = "json",
    limits: Annotated[
        bool,
        Query(
            description="add each bucket's thermal current limits (A) at its mean speed and rise"
        ),
    ] = False,
) -> dict[str, Any] | Response:
    """The history of ``[start, end]`` in at most ``max_points`` buckets, as columns: ``t``
    (the bucket's last row, epoch s), ``n`` (rows), ``temperature_c`` (degC), ``rise_k``
    (K), ``speed_rad_s`` and ``current_rms_a`` (A) each as ``_mean``, ``_min`` and ``_max``,
    ``observable_fraction`` (share of rows observed), and ``temperature_sd_k``: the RMS
    of the rows' standard deviations of the temperature estimate (from the filter's
    covariance, the square root of their mean variance), K, the same for the rise and the
    absolute temperature; null for rows stored before it was recorded; and
    ``implausible_fraction``: the mean of the rows' fractions of samples flagged implausible
    (the estimate held as a model prediction), 1; null likewise."""
    t_end = _epoch("end", end, time.time())
    t_start = _epoch("start", start, t_end - 3600.0)
    if not (math.isfinite(t_start) and math.isfinite(t_end)) or t_start >= t_end:
        raise HTTPException(422, "start: must be before end")
    cols = await anyio.to_thread.run_sync(
        store.history_buckets, drive.drive_id, t_start, t_end, max_points
    )
    if limits:
        cfg = drive.config
        cols = await anyio.to_thread.run_sync(
            with_limits, cols, cfg.motor, drive.estimator.ambient_c, cfg.limits.trip_rise_k
        )
    if format == "csv":
        return Response(to_csv(cols), media_type="text/csv")
    return {"drive_id": drive.drive_id, "start": t_start, "end": t_end, **cols}


@router.get("/ingest")
async def get_ingest(drive: ReadableDriveDep, store: StoreDep, fleet: FleetDep) -> dict[str, Any]:
    """What was applied: ``last_seq``, ``batches`` and ``samples`` (each batch exactly once,
    counted in the same commit as its effect), and the last sample's time ``last_t`` (epoch s)."""
    stats = await anyio.to_thread.run_sync(store.ingest_stats, drive.drive_id)
    try:
        last_t = (await fleet.held(drive.drive_id))["last_t"]
    except StoreError:  # scale-out, the drive's worker not answering (a takeover)
        est = fleet.estimate(drive.drive_id)  # the newest it published
        last_t = None if est is None else est.t
    return {"drive_id": drive.drive_id, "last_seq": stats.last_seq if stats else None,
            "batches": stats.batches if stats else 0, "samples": stats.samples if stats else 0,
            "last_t": last_t}  # fmt: skip


@router.get("/events")
async def get_events(
    drive: ReadableDriveDep,
    store: StoreDep,
    start: Annotated[str | None, Query(description="epoch s or ISO 8601; default 0")] = None,
    end: Annotated[str | None, Query(description="epoch s or ISO 8601; default now")] = None,
) -> list[dict[str, Any]]:
    """Data events, each with ``t`` (epoch s) and its detail: ``seq_gap`` (batches never
    received), ``time_gap`` (a pause longer than the estimator's ``max_step_s``),
    ``data_implausible`` (the samples were flagged implausible: ``reason``, ``checks``,
    ``since`` the last good estimate's time and ``flagged_at``, epoch s),
    ``data_plausible`` (they became plausible again: the same, and ``duration_s``),
    ``calibration`` (the cold resistance was calibrated and applied: ``reason`` why the
    motor was taken to be cold, ``factor`` Ra0 found / configured (1), ``ra0_before_ohm``
    ``ra0_ohm`` and ``ra0_relative_sd``), ``calibration_refused`` (a reading more than 3 sd
    from the configured Ra0, which no cold winding of the motor gives, or too little
    running: recorded, never applied; ``ra0_ohm`` null), ``calibration_armed`` (a
    standstill of 5 H/k0 seen: the next run calibrates), ``commissioned`` (a proposal
    applied: ``changes`` as ``{field: [old, new]}``, ``uncertainty``, ``note``, ``by``),
    ``cold_declared`` (an admin said the motor is at ambient: ``POST /drives/{id}/cold``)
    and in scale-out ``batch_refused`` (a batch the stream acknowledged and the worker
    refused: ``seq``, ``status``, ``message``, ``stream_seq``)."""
    t_end = _epoch("end", end, time.time())
    t_start = _epoch("start", start, 0.0)
    events = await anyio.to_thread.run_sync(store.events, drive.drive_id, t_start, t_end)
    return [{"t": e.t, "kind": e.kind, **e.detail} for e in events]
