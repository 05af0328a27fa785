"""Alarm levels with hysteresis (pure logic)."""

from __future__ import annotations

from dcmonitor.service.alarms import HYSTERESIS_K, evaluate, worst
from dcmonitor.service.schemas import Estimate, Limits, ThermalLimitsConfig

LIMITS = ThermalLimitsConfig(warning_rise_k=80.0, trip_rise_k=105.0)


def _est(rise: float, current: float = 5.0) -> Estimate:
    return Estimate(
        drive_id="d", t=1.0, speed_rad_s=80.0, speed_rpm=764.0, temperature_c=20.0 + rise,
        temperature_rise_k=rise, temperature_sd_k=1.0, current_a=current, current_rms_a=current,
        observable=True,
        limits=Limits(continuous_current_a=10.0, short_time_current_60s_a=30.0,
                      short_time_current_600s_a=15.0, time_to_limit_s=None),
        alarm="ok",
    )  # fmt: skip


def test_temperature_rises_through_warning_to_trip_and_clears_with_hysteresis() -> None:
    state: dict[str, str] = {}
    levels = []
    for rise in (70.0, 81.0, 106.0, 104.0, 101.0, 90.0, 78.0, 76.0):
        evaluate(_est(rise), LIMITS, state)
        levels.append(state.get("temperature", "ok"))
    # 104 stays trip (within 3 K), 101 eases to warning, 78 stays warning, 76 clears.
    assert levels == ["ok", "warning", "trip", "trip", "warning", "warning", "warning", "ok"]
    assert HYSTERESIS_K == 3.0


def test_current_above_the_short_time_limits() -> None:
    state: dict[str, str] = {}
    changes = evaluate(_est(20.0, current=16.0), LIMITS, state)
    assert [(c.kind, c.level, c.threshold) for c in changes] == [("current", "warning", 15.0)]
    evaluate(_est(20.0, current=31.0), LIMITS, state)
    assert state["current"] == "trip"
    assert worst(state) == "trip"
    assert evaluate(_est(20.0, current=31.0), LIMITS, state) == []  # no change, no event
