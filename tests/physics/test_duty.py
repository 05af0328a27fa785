"""The duty-cycle forecast against closed forms of the thermal model and against a
numerical integration of the same ODE over many repeated cycles (scipy, independently of
the affine maps the forecast composes)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dcmonitor.physics.duty import DutyProfile, cycle_peak_rise_k, duty_scale_limit, forecast
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.physics.thermal import steady_state_rise_k, time_to_limit_s

P = MotorParameters()
W = 86.0  # rad/s, the paper motor's rated speed


def levels(*parts: tuple[float, float, float]) -> DutyProfile:
    """Segments of (duration s, RMS current A, speed rad/s)."""
    dt, i, w = (np.array(x, dtype=np.float64) for x in zip(*parts, strict=True))
    return DutyProfile(dt, i * i, np.abs(w), w * w)


def integrate(duty: DutyProfile, theta0: float, t_end: float,
              threshold: float) -> tuple[float, float]:  # fmt: skip
    """(time the rise first reaches ``threshold`` or inf, the rise at ``t_end``) by
    integrating ``H dtheta/dt = a(t) - c(t)*theta`` segment by segment."""
    t, theta = 0.0, theta0
    k = 0
    while t_end - t > 1e-9:
        i2, w_abs, w2 = duty.i2_a2[k], duty.w_abs_rad_s[k], duty.w2[k]
        dt = min(float(duty.dt_s[k]), t_end - t)
        a = i2 * P.Ra0 + P.k_ir * w2
        c = P.k0 * (1 + P.kT * w_abs) - i2 * P.Ra0 * P.alpha

        def cross(_: float, y: np.ndarray) -> float:
            return float(y[0] - threshold)

        def rhs(_: float, y: np.ndarray, a: float = a, c: float = c) -> list[float]:
            return [(a - c * y[0]) / P.H]

        cross.terminal = True  # type: ignore[attr-defined]
        sol = solve_ivp(rhs, (0.0, dt), [theta], rtol=1e-11, atol=1e-11, events=cross)
        if sol.t_events[0].size:
            return t + float(sol.t_events[0][0]), float("nan")
        theta = float(sol.y[0, -1])
        t += dt
        k = (k + 1) % duty.dt_s.size
    return math.inf, theta


def test_a_constant_duty_settles_at_the_steady_state_and_trips_as_the_closed_form() -> None:
    duty = levels((60.0, 12.0, W))  # above the 10.47 A continuous rating
    f = forecast(P, duty, theta0_k=20.0, warning_rise_k=80.0, trip_rise_k=105.0)
    assert f.cycle_peak_rise_k == pytest.approx(steady_state_rise_k(P, 12.0, W), rel=1e-9)
    assert f.time_to_trip_s == pytest.approx(time_to_limit_s(P, 12.0, W, 20.0, 105.0), rel=1e-9)
    assert f.time_to_warning_s == pytest.approx(time_to_limit_s(P, 12.0, W, 20.0, 80.0), rel=1e-9)
    # The duty may grow until its steady state is the trip rise: below 1, it must shrink.
    scale = f.duty_scale_limit
    assert steady_state_rise_k(P, 12.0 * scale, W) == pytest.approx(105.0, rel=1e-5)
    assert 10.4 / 12.0 < scale < 10.5 / 12.0


def test_intermittent_periodic_duty_matches_the_classic_s3_closed_form() -> None:
    """On ``t_on`` at current I, off ``t_off`` at standstill and no current (no loss): the
    cyclic peak is ``theta_inf_on * (1 - x_on) / (1 - x_on * x_off)``, with ``x`` the decay
    factors exp(-t/tau) of each part (IEC 60034-1 duty S3, one thermal node)."""
    i, t_on, t_off = 16.0, 300.0, 600.0
    duty = levels((t_on, i, W), (t_off, 0.0, 0.0))
    a_on = i * i * P.Ra0 + P.k_ir * W * W
    c_on = P.k0 * (1 + P.kT * W) - i * i * P.Ra0 * P.alpha
    x_on, x_off = math.exp(-c_on * t_on / P.H), math.exp(-P.k0 * t_off / P.H)
    peak = (a_on / c_on) * (1 - x_on) / (1 - x_on * x_off)
    low = peak * x_off
    f = forecast(P, duty, 0.0, 80.0, 105.0)
    assert f.cycle_peak_rise_k == pytest.approx(peak, rel=1e-10)
    assert f.cycle_min_rise_k == pytest.approx(low, rel=1e-10)
    assert cycle_peak_rise_k(P, duty) == pytest.approx(peak, rel=1e-10)


@pytest.mark.parametrize("theta0", [0.0, 40.0, 95.0])
def test_the_time_to_trip_of_an_erratic_duty_agrees_with_integrating_its_cycles(
    theta0: float,
) -> None:
    rng = np.random.default_rng(4)
    parts = [(float(rng.uniform(20, 90)), float(rng.uniform(0, 19)), float(rng.uniform(0, 100)))
             for _ in range(12)]  # fmt: skip
    duty = levels(*parts)
    f = forecast(P, duty, theta0, 80.0, 105.0)
    assert math.isfinite(f.time_to_trip_s) and f.cycle_peak_rise_k > 105.0
    t_trip, _ = integrate(duty, theta0, 10 * f.time_to_trip_s + 1.0, 105.0)
    assert f.time_to_trip_s == pytest.approx(t_trip, rel=1e-6, abs=1e-3)
    t_warn, _ = integrate(duty, theta0, 10 * f.time_to_trip_s + 1.0, 80.0)
    if theta0 >= 80.0:
        t_warn = 0.0  # there already
    assert f.time_to_warning_s == pytest.approx(t_warn, rel=1e-6, abs=1e-3)
    # The projected rise at its points is the integrated one.
    for t, rise in zip(f.t_s[::97], f.rise_k[::97], strict=True):
        if t < f.time_to_trip_s:
            _, integ = integrate(duty, theta0, t, math.inf)
            assert rise == pytest.approx(integ, rel=1e-7, abs=1e-7)

    # Without the projection (the fleet's listing): the same figures, no points.
    bare = forecast(P, duty, theta0, 80.0, 105.0, max_points=0)
    assert bare.t_s.size == bare.rise_k.size == 0
    assert (bare.time_to_trip_s, bare.time_to_warning_s, bare.cycle_peak_rise_k,
            bare.duty_scale_limit) == (f.time_to_trip_s, f.time_to_warning_s,
                                       f.cycle_peak_rise_k, f.duty_scale_limit)  # fmt: skip
    # Thinned to at most max_points: the first point is the present, the highest kept.
    every = forecast(P, duty, theta0, 80.0, 105.0, max_points=10**9)
    assert every.t_s.size > 100
    for n in (7, 100, every.t_s.size - 1):
        few = forecast(P, duty, theta0, 80.0, 105.0, max_points=n)
        assert few.t_s.size == n and few.rise_k[0] == theta0  # as many as asked, from now
        # Each stretch's highest point, in time order (what array_split would give).
        want = [g[np.argmax(every.rise_k[g])] for g in np.array_split(np.arange(every.t_s.size), n)]
        want[0] = 0
        assert few.t_s.tolist() == every.t_s[want].tolist()


def test_a_safe_duty_never_trips_and_reports_its_margin() -> None:
    duty = levels((120.0, 9.0, W), (60.0, 4.0, 40.0), (30.0, 0.0, 0.0))
    f = forecast(P, duty, 30.0, 80.0, 105.0)
    assert f.time_to_trip_s == math.inf and f.time_to_warning_s == math.inf
    t, theta_end = integrate(duty, 30.0, 500 * duty.period_s, 105.0)  # 25 time constants
    assert t == math.inf
    assert f.cycle_min_rise_k - 1e-6 <= theta_end <= f.cycle_peak_rise_k + 1e-6  # in the cycle
    scale = f.duty_scale_limit
    assert scale > 1.0
    assert cycle_peak_rise_k(P, duty.scaled(scale)) == pytest.approx(105.0, rel=1e-5)
    assert cycle_peak_rise_k(P, duty.scaled(scale * 1.001)) > 105.0
    assert duty_scale_limit(P, duty, 105.0) == pytest.approx(scale)


def test_above_trip_already_and_a_hot_start_cooling_towards_a_safe_cycle() -> None:
    duty = levels((100.0, 5.0, W))
    hot = forecast(P, duty, 110.0, 80.0, 105.0)
    assert hot.time_to_trip_s == 0.0 and hot.time_to_warning_s == 0.0
    assert hot.rise_k[0] == pytest.approx(110.0) and hot.rise_k[-1] < 80.0  # it cools


def test_a_runaway_duty_has_no_steady_state_but_a_time_to_trip() -> None:
    duty = levels((10.0, 200.0, 0.0), (10.0, 0.0, 0.0))  # copper loss beyond any cooling
    f = forecast(P, duty, 0.0, 80.0, 105.0)
    assert f.cycle_peak_rise_k == math.inf
    t, _ = integrate(duty, 0.0, 1e5, 105.0)
    assert f.time_to_trip_s >= t and f.time_to_trip_s <= t + 10.0  # found at a boundary


def test_rows_become_segments_that_heat_as_the_rows_do() -> None:
    t = 1_800_000_000.0 + np.arange(600.0)
    current = np.where((np.arange(600) // 37) % 2 == 0, 14.0, 3.0)
    speed = np.where((np.arange(600) // 53) % 2 == 0, 86.0, 20.0)
    fine = DutyProfile(np.ones(600), current**2, speed, speed**2)
    coarse = DutyProfile.from_samples(t, current, speed, segment_s=10.0)
    assert coarse.period_s == pytest.approx(600.0) and coarse.dt_s.size == 60
    # Averaged within 10 s against a thermal time constant of about an hour: the same cycle.
    assert cycle_peak_rise_k(P, coarse) == pytest.approx(cycle_peak_rise_k(P, fine), abs=0.05)
    with pytest.raises(ValueError, match="t_s"):
        DutyProfile.from_samples(t[::-1], current, speed)
