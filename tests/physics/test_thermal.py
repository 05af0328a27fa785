"""Thermal limits against closed forms, substitution and scipy's solve_ivp (model.md §7)."""

from __future__ import annotations

import dataclasses
import math

import pytest
from scipy.integrate import solve_ivp

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.physics.thermal import (
    ThermalLimits,
    continuous_current_limit_a,
    cooling_time_s,
    rise_after_k,
    short_time_current_limit_a,
    steady_state_rise_k,
    thermal_limits,
    thermal_time_constant_s,
    time_to_limit_s,
)

P = MotorParameters()
# c = k0 - I^2*Ra0*alpha is exactly 0 at I = 2 A, standstill (all values are binary fractions).
P_NEUTRAL = MotorParameters(Ra0=2.0, alpha=0.03125, k0=0.25, k_ir=0.0)
RUNAWAY_A = 20.0  # I^2*Ra0*alpha = 5.488 W/K > k0 = 4.33 W/K


def coefficients(p: MotorParameters, current_a: float, speed_rad_s: float) -> tuple[float, float]:
    w = abs(speed_rad_s)
    a = current_a**2 * p.Ra0 + p.k_ir * w**2
    c = p.k0 * (1.0 + p.kT * w) - current_a**2 * p.Ra0 * p.alpha
    return a, c


def integrate_rise(
    p: MotorParameters, current_a: float, speed_rad_s: float, theta0_k: float, duration_s: float
) -> float:
    a, c = coefficients(p, current_a, speed_rad_s)
    sol = solve_ivp(
        lambda _t, y: [(a - c * y[0]) / p.H],
        (0.0, duration_s),
        [theta0_k],
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
    )
    return float(sol.y[0, -1])


def test_steady_state_rise_is_a_over_c() -> None:
    a, c = coefficients(P, 7.75, 86.0)
    assert steady_state_rise_k(P, 7.75, 86.0) == pytest.approx(a / c, rel=1e-14)


def test_steady_state_rise_is_infinite_in_runaway() -> None:
    assert steady_state_rise_k(P, RUNAWAY_A, 0.0) == math.inf


def test_steady_state_rise_is_infinite_when_c_is_zero() -> None:
    assert steady_state_rise_k(P_NEUTRAL, 2.0, 0.0) == math.inf


def test_reverse_rotation_heats_like_forward_rotation() -> None:
    assert steady_state_rise_k(P, 7.75, -86.0) == steady_state_rise_k(P, 7.75, 86.0)


@pytest.mark.parametrize(
    ("current_a", "speed_rad_s", "theta0_k", "duration_s"),
    [(7.75, 86.0, 0.0, 3600.0), (0.0, 0.0, 80.0, 7200.0), (RUNAWAY_A, 0.0, 30.0, 3600.0)],
    ids=["heating", "cooling", "runaway"],
)
def test_rise_after_matches_solve_ivp(
    current_a: float, speed_rad_s: float, theta0_k: float, duration_s: float
) -> None:
    expected = integrate_rise(P, current_a, speed_rad_s, theta0_k, duration_s)
    actual = rise_after_k(P, current_a, speed_rad_s, theta0_k, duration_s)
    assert actual == pytest.approx(expected, rel=1e-9)


def test_rise_after_is_linear_when_c_is_zero() -> None:
    a, _ = coefficients(P_NEUTRAL, 2.0, 0.0)
    expected = 10.0 + a * 500.0 / P_NEUTRAL.H
    assert rise_after_k(P_NEUTRAL, 2.0, 0.0, 10.0, 500.0) == pytest.approx(expected, rel=1e-15)


def test_rise_after_is_accurate_for_tiny_steps() -> None:
    a, c = coefficients(P, 7.75, 86.0)
    x = -c * 1e-3 / P.H
    increment = (a - c * 20.0) * 1e-3 / P.H * (1.0 + x / 2.0)  # Taylor, error ~ x^2/6
    assert rise_after_k(P, 7.75, 86.0, 20.0, 1e-3) - 20.0 == pytest.approx(increment, rel=1e-9)


def test_rise_after_zero_duration_is_initial_rise() -> None:
    assert rise_after_k(P, 7.75, 86.0, 42.0, 0.0) == 42.0


def test_rise_after_long_runaway_is_infinite() -> None:
    assert rise_after_k(P, RUNAWAY_A, 0.0, 30.0, 1e9) == math.inf


def test_rise_after_rejects_negative_duration() -> None:
    with pytest.raises(ValueError, match=r"^duration_s: must be >= 0$"):
        rise_after_k(P, 7.75, 86.0, 0.0, -1.0)


def test_rise_after_rejects_non_finite_theta0() -> None:
    with pytest.raises(ValueError, match=r"^theta0_k: must be finite$"):
        rise_after_k(P, 7.75, 86.0, math.nan, 1.0)


def test_rise_after_rejects_infinite_current() -> None:
    with pytest.raises(ValueError, match=r"^current_a: must be finite$"):
        rise_after_k(P, math.inf, 86.0, 0.0, 1.0)


def test_continuous_limit_of_paper_motor_is_its_rating() -> None:
    assert continuous_current_limit_a(P, 86.0, 105.0) == pytest.approx(10.47, abs=0.01)


def test_continuous_limit_has_steady_rise_theta_max() -> None:
    current = continuous_current_limit_a(P, 50.0, 80.0)
    assert steady_state_rise_k(P, current, 50.0) == pytest.approx(80.0, rel=1e-12)


def test_continuous_limit_at_standstill() -> None:
    expected = math.sqrt(P.k0 * 105.0 / (P.Ra0 * (1.0 + P.alpha * 105.0)))
    assert continuous_current_limit_a(P, 0.0, 105.0) == pytest.approx(expected, rel=1e-15)


def test_continuous_limit_is_zero_when_iron_loss_alone_exceeds_limit() -> None:
    lossy = MotorParameters(k_ir=1.0)
    assert continuous_current_limit_a(lossy, 100.0, 105.0) == 0.0


@pytest.mark.parametrize("theta_max_k", [0.0, -5.0])
def test_continuous_limit_rejects_non_positive_theta_max(theta_max_k: float) -> None:
    with pytest.raises(ValueError, match=r"^theta_max_k: must be > 0$"):
        continuous_current_limit_a(P, 86.0, theta_max_k)


def test_continuous_limit_rejects_nan_theta_max() -> None:
    with pytest.raises(ValueError, match=r"^theta_max_k: must be finite$"):
        continuous_current_limit_a(P, 86.0, math.nan)


@pytest.mark.parametrize(
    ("theta0_k", "horizon_s"), [(50.0, 60.0), (50.0, 600.0), (0.0, 60.0), (110.0, 3600.0)]
)
def test_short_time_limit_reaches_theta_max_at_horizon(theta0_k: float, horizon_s: float) -> None:
    current = short_time_current_limit_a(P, 86.0, theta0_k, 105.0, horizon_s)
    assert current > 0.0
    assert rise_after_k(P, current, 86.0, theta0_k, horizon_s) == pytest.approx(105.0, abs=1e-6)


def test_short_time_limit_shrinks_with_horizon() -> None:
    limits = [short_time_current_limit_a(P, 86.0, 50.0, 105.0, t) for t in (60.0, 600.0, 6000.0)]
    assert limits[0] > limits[1] > limits[2] > continuous_current_limit_a(P, 86.0, 105.0)


def test_short_time_limit_tends_to_continuous_limit() -> None:
    current = short_time_current_limit_a(P, 86.0, 50.0, 105.0, 1e7)
    assert current == pytest.approx(continuous_current_limit_a(P, 86.0, 105.0), rel=1e-9)


def test_short_time_limit_is_zero_when_even_cooling_ends_too_hot() -> None:
    assert short_time_current_limit_a(P, 0.0, 150.0, 105.0, 60.0) == 0.0


def test_short_time_limit_rejects_zero_horizon() -> None:
    with pytest.raises(ValueError, match=r"^horizon_s: must be > 0$"):
        short_time_current_limit_a(P, 86.0, 50.0, 105.0, 0.0)


@pytest.mark.parametrize(("current_a", "theta0_k"), [(12.0, 50.0), (15.0, 0.0), (RUNAWAY_A, 30.0)])
def test_time_to_limit_reaches_theta_max(current_a: float, theta0_k: float) -> None:
    t = time_to_limit_s(P, current_a, 0.0, theta0_k, 105.0)
    assert 0.0 < t < math.inf
    assert rise_after_k(P, current_a, 0.0, theta0_k, t) == pytest.approx(105.0, rel=1e-12)


def test_time_to_limit_matches_closed_form() -> None:
    a, c = coefficients(P, 12.0, 86.0)
    expected = -(P.H / c) * math.log((105.0 - a / c) / (50.0 - a / c))
    assert time_to_limit_s(P, 12.0, 86.0, 50.0, 105.0) == pytest.approx(expected, rel=1e-12)


def test_time_to_limit_is_linear_when_c_is_zero() -> None:
    a, _ = coefficients(P_NEUTRAL, 2.0, 0.0)
    expected = (100.0 - 10.0) * P_NEUTRAL.H / a
    assert time_to_limit_s(P_NEUTRAL, 2.0, 0.0, 10.0, 100.0) == pytest.approx(expected, rel=1e-15)


def test_time_to_limit_is_zero_when_already_at_limit() -> None:
    assert time_to_limit_s(P, 0.0, 0.0, 105.0, 105.0) == 0.0


def test_time_to_limit_is_infinite_below_continuous_limit() -> None:
    assert time_to_limit_s(P, 7.75, 86.0, 50.0, 105.0) == math.inf


def test_time_to_limit_is_infinite_when_runaway_falls_away() -> None:
    a, c = coefficients(P, RUNAWAY_A, 0.0)
    assert time_to_limit_s(P, RUNAWAY_A, 0.0, a / c - 10.0, 105.0) == math.inf


def test_cooling_time_at_standstill_matches_closed_form() -> None:
    expected = P.H / P.k0 * math.log(100.0 / 40.0)
    assert cooling_time_s(P, 100.0, 40.0) == pytest.approx(expected, rel=1e-12)


def test_cooling_time_at_speed_reaches_threshold() -> None:
    t = cooling_time_s(P, 100.0, 40.0, speed_rad_s=-96.3)
    assert rise_after_k(P, 0.0, 96.3, 100.0, t) == pytest.approx(40.0, rel=1e-12)


def test_cooling_time_is_zero_when_already_cool() -> None:
    assert cooling_time_s(P, 30.0, 40.0) == 0.0


def test_cooling_time_is_infinite_when_iron_loss_holds_rise_above_threshold() -> None:
    assert steady_state_rise_k(P, 0.0, 96.3) > 5.0
    assert cooling_time_s(P, 100.0, 5.0, speed_rad_s=96.3) == math.inf


def test_cooling_to_ambient_at_standstill_never_ends() -> None:
    assert cooling_time_s(P, 100.0, 0.0) == math.inf


def test_time_constant_is_h_over_c() -> None:
    expected = P.H / (P.k0 * (1.0 + P.kT * 86.0))
    assert thermal_time_constant_s(P, 0.0, -86.0) == pytest.approx(expected, rel=1e-15)


def test_time_constant_is_infinite_in_runaway() -> None:
    assert thermal_time_constant_s(P, RUNAWAY_A, 0.0) == math.inf


def test_thermal_limits_bundles_the_single_limits() -> None:
    assert thermal_limits(P, 12.0, 86.0, 50.0, 105.0) == ThermalLimits(
        continuous_current_a=continuous_current_limit_a(P, 86.0, 105.0),
        short_time_current_60s_a=short_time_current_limit_a(P, 86.0, 50.0, 105.0, 60.0),
        short_time_current_600s_a=short_time_current_limit_a(P, 86.0, 50.0, 105.0, 600.0),
        time_to_limit_s=time_to_limit_s(P, 12.0, 86.0, 50.0, 105.0),
        steady_state_rise_k=steady_state_rise_k(P, 12.0, 86.0),
    )


def test_thermal_limits_is_frozen() -> None:
    limits = thermal_limits(P, 7.75, 86.0, 20.0, 105.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        limits.time_to_limit_s = 0.0  # type: ignore[misc]


@pytest.mark.parametrize("current_a", [0.0, 7.75, 2.0, RUNAWAY_A, 1e3])
@pytest.mark.parametrize("speed_rad_s", [0.0, -96.3, 400.0])
@pytest.mark.parametrize("theta0_k", [-20.0, 0.0, 150.0])
def test_no_function_returns_nan(current_a: float, speed_rad_s: float, theta0_k: float) -> None:
    limits = thermal_limits(P, current_a, speed_rad_s, theta0_k, 105.0)
    values = [
        *dataclasses.astuple(limits),
        rise_after_k(P, current_a, speed_rad_s, theta0_k, 1e6),
        cooling_time_s(P, theta0_k, 10.0, speed_rad_s),
        thermal_time_constant_s(P, current_a, speed_rad_s),
    ]
    assert not any(math.isnan(v) for v in values)
