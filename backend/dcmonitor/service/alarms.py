"""Alarm logic with hysteresis (pure): temperature rise and current against the thermal limits.

- ``temperature``: warning at ``warning_rise_k``, trip at ``trip_rise_k``; an
  alarm clears only ``HYSTERESIS_K`` below its threshold.
- ``current``: warning while the RMS current exceeds the 600 s short-time
  limit, trip while it exceeds the 60 s limit (the motor would reach its trip
  temperature within a minute); clears ``HYSTERESIS_FRACTION`` below.
- ``cooling``: warning while the cooling-fault detector's verdict stands (the
  winding runs hotter than its own thermal model says for its losses); its
  hysteresis is the detector's (it clears at half its threshold, sustained).
"""

from __future__ import annotations

from dataclasses import dataclass

from dcmonitor.service.schemas import Estimate, ThermalLimitsConfig

HYSTERESIS_K = 3.0
HYSTERESIS_FRACTION = 0.05
LEVELS = ("ok", "warning", "trip")


@dataclass(frozen=True)
class AlarmChange:
    kind: str  # "temperature" | "current" | "cooling"
    level: str  # the new level: "ok" | "warning" | "trip"
    value: float  # K for temperature (and the cooling residual), A for current
    threshold: float


def _level(value: float, warn: float, trip: float, prev: str, margin_w: float,
           margin_t: float) -> str:  # fmt: skip
    if value >= trip or (prev == "trip" and value > trip - margin_t):
        return "trip"
    if value >= warn or (prev in ("warning", "trip") and value > warn - margin_w):
        return "warning"
    return "ok"


def evaluate(
    est: Estimate, limits: ThermalLimitsConfig, state: dict[str, str]
) -> list[AlarmChange]:
    """New levels for ``state`` (kind -> level, updated in place); the changes made."""
    changes = []
    temp = _level(est.temperature_rise_k, limits.warning_rise_k, limits.trip_rise_k,
                  state.get("temperature", "ok"), HYSTERESIS_K, HYSTERESIS_K)  # fmt: skip
    i600 = est.limits.short_time_current_600s_a
    i60 = est.limits.short_time_current_60s_a
    cur = _level(est.current_rms_a, i600, max(i60, i600), state.get("current", "ok"),
                 HYSTERESIS_FRACTION * i600, HYSTERESIS_FRACTION * i60)  # fmt: skip
    cool = est.cooling
    cooling = "warning" if cool.alarm else "ok"
    for kind, level, value, threshold in (
        ("temperature", temp, est.temperature_rise_k,
         limits.trip_rise_k if temp == "trip" else limits.warning_rise_k),
        ("current", cur, est.current_rms_a, i60 if cur == "trip" else i600),
        ("cooling", cooling, cool.residual_k or 0.0, cool.threshold_k or 0.0),
    ):  # fmt: skip
        if state.get(kind, "ok") != level:
            state[kind] = level
            changes.append(AlarmChange(kind, level, value, threshold))
    return changes


def worst(state: dict[str, str]) -> str:
    """The most severe level of a drive."""
    return max(state.values(), key=LEVELS.index, default="ok")
