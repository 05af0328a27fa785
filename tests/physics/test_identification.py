"""Thermal parameter identification by round trip on synthetic data (model.md §8)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from dcmonitor.physics.identification import (
    SteadyStateTest,
    ThermalIdentification,
    fit_time_constant_s,
    identify_heat_transfer,
    identify_thermal_parameters,
    rise_from_resistance_k,
    thermal_capacity_j_per_k,
)
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.physics.thermal import rise_after_k, steady_state_rise_k, thermal_time_constant_s

TRUE = MotorParameters(k0=5.1, kT=0.0023, k_ir=0.0037, H=21000.0)
# (current A, speed rad/s): the paper's locked-rotor, no-load and full-load operating points.
PAPER_POINTS = [(8.2, 0.0), (0.4, 96.3), (7.75, 86.0)]
EXTRA_POINTS = [(5.0, 40.0), (9.0, -60.0)]
HEATING_T_S = np.linspace(0.0, 4.0 * 3600.0, 49)


def synthetic_test(current_a: float, speed_rad_s: float) -> SteadyStateTest:
    rise = steady_state_rise_k(TRUE, current_a, speed_rad_s)
    return SteadyStateTest(current_a=current_a, speed_rad_s=speed_rad_s, rise_k=rise)


def heating_curve() -> np.ndarray:
    return np.array([rise_after_k(TRUE, 7.75, 86.0, 0.0, float(t)) for t in HEATING_T_S])


def test_rise_from_resistance() -> None:
    assert rise_from_resistance_k(4.2, 3.43, 0.004) == pytest.approx((4.2 / 3.43 - 1.0) / 0.004)


def test_rise_from_resistance_rejects_zero_alpha() -> None:
    with pytest.raises(ValueError, match=r"^alpha: must be > 0$"):
        rise_from_resistance_k(4.2, 3.43, 0.0)


def test_steady_state_test_rejects_nan_rise() -> None:
    with pytest.raises(ValueError, match=r"^rise_k: must be finite$"):
        SteadyStateTest(current_a=8.2, speed_rad_s=0.0, rise_k=float("nan"))


def test_heat_transfer_round_trip_from_three_tests() -> None:
    tests = [synthetic_test(i, w) for i, w in PAPER_POINTS]
    k0, kT, k_ir = identify_heat_transfer(tests, TRUE.Ra0, TRUE.alpha)
    assert (k0, kT, k_ir) == pytest.approx((TRUE.k0, TRUE.kT, TRUE.k_ir), rel=1e-6)


def test_heat_transfer_round_trip_from_five_tests() -> None:
    tests = [synthetic_test(i, w) for i, w in PAPER_POINTS + EXTRA_POINTS]
    k0, kT, k_ir = identify_heat_transfer(tests, TRUE.Ra0, TRUE.alpha)
    assert (k0, kT, k_ir) == pytest.approx((TRUE.k0, TRUE.kT, TRUE.k_ir), rel=1e-6)


def test_heat_transfer_with_noise_solves_the_normal_equations() -> None:
    rng = np.random.default_rng(20240611)
    clean = [synthetic_test(i, w) for i, w in PAPER_POINTS + EXTRA_POINTS]
    tests = [
        SteadyStateTest(t.current_a, t.speed_rad_s, t.rise_k + rng.normal(0.0, 0.5)) for t in clean
    ]
    rise = np.array([t.rise_k for t in tests])
    speed = np.abs([t.speed_rad_s for t in tests])
    current = np.array([t.current_a for t in tests])
    design = np.column_stack([rise, speed * rise, -(speed**2)])
    losses = current**2 * TRUE.Ra0 * (1.0 + TRUE.alpha * rise)
    k0, m, k_ir = np.linalg.solve(design.T @ design, design.T @ losses)
    expected = (k0, m / k0, k_ir)
    assert identify_heat_transfer(tests, TRUE.Ra0, TRUE.alpha) == pytest.approx(expected, rel=1e-8)


def test_heat_transfer_equals_paper_sequential_procedure() -> None:
    ra0, alpha = 3.43, 0.004
    (i1, _, t1), (i2, w2, t2), (i3, w3, t3) = [
        (8.2, 0.0, 69.0),
        (0.4, 96.3, 7.0),
        (7.75, 86.0, 56.5),
    ]
    k0 = i1**2 * ra0 * (1.0 + alpha * t1) / t1
    # k_ir*w^2 - (k0*w*theta)*kT = k0*theta - i^2*Ra0*(1 + alpha*theta), for tests 2 and 3
    lhs = np.array([[w2**2, -k0 * w2 * t2], [w3**2, -k0 * w3 * t3]])
    rhs = np.array(
        [k0 * t2 - i2**2 * ra0 * (1.0 + alpha * t2), k0 * t3 - i3**2 * ra0 * (1.0 + alpha * t3)]
    )
    k_ir, kT = np.linalg.solve(lhs, rhs)
    tests = [SteadyStateTest(8.2, 0.0, 69.0), SteadyStateTest(0.4, 96.3, 7.0)]
    tests.append(SteadyStateTest(7.75, 86.0, 56.5))
    assert identify_heat_transfer(tests, ra0, alpha) == pytest.approx((k0, kT, k_ir), rel=1e-12)


def test_heat_transfer_rejects_tests_at_one_speed() -> None:
    tests = [synthetic_test(i, 86.0) for i in (4.0, 6.0, 8.0)]
    with pytest.raises(ValueError) as excinfo:
        identify_heat_transfer(tests, TRUE.Ra0, TRUE.alpha)
    assert str(excinfo.value) == (
        "tests: need a locked-rotor test and two tests at different speeds "
        "(rank 2 of 3; speeds in rad/s: 86)"
    )


def test_heat_transfer_rejects_fewer_than_three_tests() -> None:
    tests = [synthetic_test(i, w) for i, w in PAPER_POINTS[:2]]
    with pytest.raises(ValueError) as excinfo:
        identify_heat_transfer(tests, TRUE.Ra0, TRUE.alpha)
    assert str(excinfo.value) == (
        "tests: need a locked-rotor test and two tests at different speeds, got 2 tests"
    )


def test_time_constant_from_closed_form_heating_curve() -> None:
    final = steady_state_rise_k(TRUE, 7.75, 86.0)
    tau = fit_time_constant_s(HEATING_T_S, heating_curve(), final)
    assert tau == pytest.approx(thermal_time_constant_s(TRUE, 7.75, 86.0), rel=1e-9)


def test_time_constant_fit_from_warm_start() -> None:
    t = np.linspace(0.0, 7200.0, 13)
    rise = 60.0 + (25.0 - 60.0) * np.exp(-t / 2500.0)
    assert fit_time_constant_s(t, rise, 60.0) == pytest.approx(2500.0, rel=1e-12)


def test_time_constant_fit_ignores_points_at_or_above_final() -> None:
    t = np.array([0.0, 1000.0, 2000.0, 3000.0, 9000.0, 9500.0])
    rise = 40.0 * -np.expm1(-t / 1500.0)
    rise[4:] = [40.0, 40.3]
    assert fit_time_constant_s(t, rise, 40.0) == pytest.approx(1500.0, rel=1e-12)


def test_time_constant_fit_is_weighted_log_linear_least_squares() -> None:
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 10800.0, 37)
    rise = 50.0 * -np.expm1(-t / 3000.0) + rng.normal(0.0, 0.2, t.size)
    gap = 50.0 - rise
    slope, _ = np.polyfit(t[gap > 0], np.log(gap[gap > 0]), 1, w=gap[gap > 0])
    assert fit_time_constant_s(t, rise, 50.0) == pytest.approx(-1.0 / slope, rel=1e-9)


def test_time_constant_fit_rejects_too_few_usable_points() -> None:
    with pytest.raises(ValueError) as excinfo:
        fit_time_constant_s([0.0, 100.0, 200.0], [10.0, 20.0, 30.0], 25.0)
    assert str(excinfo.value) == (
        "rise_k: need at least 3 points below final_rise_k at different times, got 2"
    )


def test_thermal_capacity_paper_formula() -> None:
    assert thermal_capacity_j_per_k(3360.0, 4.33, 0.0028, -86.0) == pytest.approx(
        3360.0 * 4.33 * (1.0 + 0.0028 * 86.0), rel=1e-15
    )


def test_thermal_capacity_with_heating_current() -> None:
    tau = thermal_time_constant_s(TRUE, 7.75, 86.0)
    h = thermal_capacity_j_per_k(
        tau, TRUE.k0, TRUE.kT, 86.0, current_a=7.75, Ra0=TRUE.Ra0, alpha=TRUE.alpha
    )
    assert h == pytest.approx(TRUE.H, rel=1e-12)


def test_full_identification_round_trip() -> None:
    locked, no_load, full = (synthetic_test(i, w) for i, w in PAPER_POINTS)
    result = identify_thermal_parameters(
        locked, no_load, full, HEATING_T_S, heating_curve(), TRUE.Ra0, TRUE.alpha
    )
    expected = (TRUE.k0, TRUE.kT, TRUE.k_ir, TRUE.H, thermal_time_constant_s(TRUE, 7.75, 86.0))
    assert (result.k0, result.kT, result.k_ir, result.H, result.time_constant_s) == pytest.approx(
        expected, rel=1e-6
    )


def test_full_identification_uses_extra_tests() -> None:
    locked, no_load, full = (synthetic_test(i, w) for i, w in PAPER_POINTS)
    bad_no_load = SteadyStateTest(no_load.current_a, no_load.speed_rad_s, no_load.rise_k + 1.0)
    extra = [synthetic_test(i, w) for i, w in EXTRA_POINTS]
    with_extra = identify_thermal_parameters(
        locked, bad_no_load, full, HEATING_T_S, heating_curve(), TRUE.Ra0, TRUE.alpha, extra
    )
    without = identify_thermal_parameters(
        locked, bad_no_load, full, HEATING_T_S, heating_curve(), TRUE.Ra0, TRUE.alpha
    )
    assert abs(with_extra.kT - TRUE.kT) < abs(without.kT - TRUE.kT)


def test_identification_applies_to_parameters() -> None:
    result = ThermalIdentification(k0=5.1, kT=0.0023, k_ir=0.0037, H=21000.0, time_constant_s=1.0)
    assert result.apply_to(MotorParameters()) == TRUE


def test_identification_apply_rejects_out_of_bounds_values() -> None:
    result = ThermalIdentification(k0=5.1, kT=-0.001, k_ir=0.0037, H=21000.0, time_constant_s=1.0)
    with pytest.raises(ValidationError, match="kT"):
        result.apply_to(MotorParameters())
