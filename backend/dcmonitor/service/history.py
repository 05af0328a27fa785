"""History as CSV, thermal limits per bucket, and the numpy reference of the store's SQL
bucketing (used by its tests)."""

from __future__ import annotations

import csv
import io
import math
from typing import Any

import numpy as np

from dcmonitor.physics import thermal
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.store import HistoryRow

FIELDS = ("temperature_c", "rise_k", "speed_rad_s", "current_rms_a")


def downsample(
    rows: list[HistoryRow], start: float, end: float, max_points: int,
    block_s: float | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Columns per bucket: ``t`` (last row's time, epoch s), ``<field>_mean|_min|_max``, ``n``.

    Buckets split ``[start, end]`` evenly; empty buckets are left out, so gaps
    stay gaps. ``observable_fraction`` tells how much of a bucket was observed.
    ``temperature_sd_k`` is the RMS of the rows' temperature standard deviations,
    the square root of their mean variance, K (rows without one left out; None if
    none has one); ``implausible_fraction`` the mean of the rows' fractions of samples
    flagged implausible, 1 (likewise).
    With ``block_s`` (s), as read from the store's rollup: rows go whole blocks
    ``[b*block_s, (b+1)*block_s)`` at a time, each to the bucket holding its start.
    """
    if block_s is not None:
        lo, hi = math.floor(start / block_s), math.floor(end / block_s)
        rows = [r for r in rows if lo <= math.floor(r.t / block_s) <= hi]
    else:
        rows = [r for r in rows if start <= r.t <= end]
    if not rows:
        empty: dict[str, Any] = {f"{f}_{s}": [] for f in FIELDS for s in ("mean", "min", "max")}
        return {"t": [], "n": [], **empty, "observable_fraction": [], "temperature_sd_k": [],
                "implausible_fraction": []}  # fmt: skip
    t = np.array([r.t for r in rows])
    at = t if block_s is None else np.maximum(np.floor(t / block_s) * block_s, start)
    width = (end - start) / max_points
    idx = (
        np.minimum(((at - start) / width).astype(np.int64), max_points - 1)
        if width > 0
        else (np.zeros(t.size, np.int64))
    )
    _, first = np.unique(idx, return_index=True)
    bounds = np.append(first, t.size)
    out: dict[str, Any] = {"t": [float(t[b - 1]) for b in bounds[1:]],
                           "n": np.diff(bounds).tolist()}  # fmt: skip
    for f in FIELDS:
        v = np.array([getattr(r, f) for r in rows])
        out[f"{f}_mean"] = np.add.reduceat(v, first).__truediv__(np.diff(bounds)).tolist()
        out[f"{f}_min"] = np.minimum.reduceat(v, first).tolist()
        out[f"{f}_max"] = np.maximum.reduceat(v, first).tolist()
    obs = np.array([r.observable for r in rows], dtype=np.float64)
    out["observable_fraction"] = (np.add.reduceat(obs, first) / np.diff(bounds)).tolist()
    has_sd = np.array([r.temperature_sd_k is not None for r in rows])
    var = np.array([r.temperature_sd_k**2 if r.temperature_sd_k is not None else 0.0
                    for r in rows])  # fmt: skip
    var_sum = np.add.reduceat(var, first)
    var_n = np.add.reduceat(has_sd.astype(np.int64), first)
    out["temperature_sd_k"] = [math.sqrt(s / k) if k else None
                               for s, k in zip(var_sum, var_n, strict=True)]  # fmt: skip
    has_f = np.array([r.implausible_fraction is not None for r in rows])
    flagged = np.array([r.implausible_fraction or 0.0 for r in rows], dtype=np.float64)
    f_sum = np.add.reduceat(flagged, first)
    f_n = np.add.reduceat(has_f.astype(np.int64), first)
    out["implausible_fraction"] = [float(s / k) if k else None
                                   for s, k in zip(f_sum, f_n, strict=True)]  # fmt: skip
    return out


LIMIT_FIELDS = ("continuous_current_a", "short_time_current_60s_a", "short_time_current_600s_a")


def with_limits(
    columns: dict[str, Any], motor: MotorParameters, ambient_c: float, trip_rise_k: float
) -> dict[str, Any]:
    """``columns`` plus each bucket's thermal current limits (A), at its mean speed and rise.

    The same functions as the live estimate's limits (model.md §7), so a chart can show
    the limits over a span it loads from history rather than only from the moment it opened.
    """
    p = motor.at_ambient(ambient_c)
    out: dict[str, list[float]] = {f: [] for f in LIMIT_FIELDS}
    for w, rise, i in zip(columns["speed_rad_s_mean"], columns["rise_k_mean"],
                          columns["current_rms_a_mean"], strict=True):  # fmt: skip
        lim = thermal.thermal_limits(p, i, w, rise, trip_rise_k)
        out["continuous_current_a"].append(lim.continuous_current_a)
        out["short_time_current_60s_a"].append(lim.short_time_current_60s_a)
        out["short_time_current_600s_a"].append(lim.short_time_current_600s_a)
    return columns | out


def to_csv(columns: dict[str, Any]) -> str:
    names = list(columns)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*(columns[n] for n in names), strict=True):
        w.writerow(row)
    return buf.getvalue()
