"""Intervals without current: the EMF and the DC resistance (estimation/zero_current.py),
and the temperature's range (samples that ask for a winding the motor cannot have)."""

import numpy as np
import pytest

from dcmonitor.estimation.estimator import DriveEstimator, rise_range_k
from dcmonitor.estimation.results import Estimates, check_names
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import Converter, Gateway, PlantParameters
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S, PAPER_SPEED
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import Simulation, simulate

FULL_LOAD = [Segment(0.0, speed_ref_rad_s=PAPER_SPEED, load_nm_s_per_rad=PAPER_LOAD_NM_S)]


def _run(choke_h: float, ppm: float, duration_s: float, semantics: str = "interval_mean",
         motor: MotorParameters | None = None) -> Simulation:  # fmt: skip
    gateway = Gateway(clock_error_ppm=ppm, sample_semantics=semantics)  # type: ignore[arg-type]
    plant = PlantParameters(converter=Converter(choke_h=choke_h), gateway=gateway,
                            motor=motor or MotorParameters())  # fmt: skip
    return simulate(plant, FULL_LOAD, duration_s, 1000.0, seed=3)


def _estimate(sim: Simulation, **update: object) -> tuple[Estimates, DriveEstimator]:
    est = DriveEstimator(MotorParameters(), EstimatorSettings(**update))  # type: ignore[arg-type]
    return est.process(sim.t, sim.va, sim.ia, every_s=1.0), est


def _errors(sim: Simulation, rows: Estimates, after_s: float) -> tuple[float, float]:
    t = sim.truth_column("t")
    late = rows.t_s > after_s
    theta = np.interp(rows.t_s, t, sim.truth_column("theta_w"))[late]
    omega = np.interp(rows.t_s, t, sim.truth_column("omega"))[late]
    return (float(np.max(np.abs(rows.theta_k[late] - theta))),
            float(np.max(np.abs(rows.omega_rad_s[late] / omega - 1.0))))  # fmt: skip


@pytest.fixture(scope="module")
def locked_nochoke() -> Simulation:
    """No choke (discontinuous conduction), the gateway's clock locked to the mains: the
    ripple's harmonics 9 and 11 alias onto the 100 Hz ripple the resistance is read from."""
    return _run(0.0, 0.0, 600.0)


def test_without_a_choke_the_dc_resistance_reads_through_the_aliasing(
    locked_nochoke: Simulation,
) -> None:
    rows, est = _estimate(locked_nochoke)
    theta_err, speed_err = _errors(locked_nochoke, rows, 300.0)
    assert theta_err < 1.5  # K
    assert speed_err < 0.01  # the largest second's error, not the RMS
    ripple, _ = _estimate(locked_nochoke, zero_current_readings=False)
    theta_ripple, speed_ripple = _errors(locked_nochoke, ripple, 300.0)
    assert theta_ripple > 10.0  # K: what the ripple alone reads when the clock is locked
    assert speed_ripple > 3.0 * speed_err
    assert est.counters.numeric_resets == 0


def test_with_a_choke_no_interval_is_without_current_and_nothing_changes() -> None:
    sim = _run(0.15, 30.0, 120.0)
    assert np.min(np.abs(sim.ia[sim.t > 5.0])) > 1.0  # continuous conduction
    # From rest the first samples carry none: both filters go on from the same state.
    k = int(np.searchsorted(sim.t, 5.0))
    on = DriveEstimator(MotorParameters(), EstimatorSettings())
    on.process(sim.t[:k], sim.va[:k], sim.ia[:k], every_s=1.0)
    off = DriveEstimator(MotorParameters(), EstimatorSettings(zero_current_readings=False))
    off.restore(on.snapshot(), other_parameters=True)
    a = on.process(sim.t[k:], sim.va[k:], sim.ia[k:], every_s=1.0)
    b = off.process(sim.t[k:], sim.va[k:], sim.ia[k:], every_s=1.0)
    np.testing.assert_array_equal(a.theta_k, b.theta_k)
    np.testing.assert_array_equal(a.omega_rad_s, b.omega_rad_s)


def test_the_range_is_widened_by_the_ra0_uncertainty() -> None:
    assert rise_range_k(EstimatorSettings(ra0_relative_sd=0.0), 0.004) == (-20.0, 200.0)
    lo, hi = rise_range_k(EstimatorSettings(ra0_relative_sd=0.005), 0.004)
    assert lo == pytest.approx(-20.0 - 0.92 * 3.125) and hi == pytest.approx(200.0 + 1.8 * 3.125)


def test_a_motor_8_percent_below_its_datasheet_ra0_is_not_out_of_range() -> None:
    # Read with the nominal Ra0 its cold winding is about -20 K: a motor of this type.
    sim = _run(0.15, 30.0, 120.0, motor=MotorParameters().model_copy(
        update={"Ra0": 0.92 * MotorParameters().Ra0}))  # fmt: skip
    rows, est = _estimate(sim)
    assert -25.0 < float(np.median(rows.theta_k[rows.t_s > 60.0])) < -15.0
    assert est.counters.flagged == 0


def test_point_samples_are_held_inside_the_range_and_flagged_out_of_range() -> None:
    # Point samples of a thyristor bridge where interval means are configured: the ripple
    # then reads a resistance far below the cold one.
    sim = _run(0.15, 0.0, 400.0, semantics="instantaneous")
    rows, est = _estimate(sim)
    lo, hi = rise_range_k(EstimatorSettings(), MotorParameters().alpha)
    assert np.all((rows.theta_k >= lo) & (rows.theta_k <= hi))
    assert est.counters.numeric_resets == 0
    late = rows.t_s > 200.0
    assert np.mean(rows.flagged_fraction[late]) > 0.9
    assert "out_of_range" in check_names(int(rows.implausible_checks[late][-1]))
    # Once they have asked for it, the same samples are held to the range before the Ra0
    # uncertainty widened it: after the first hold the estimate stays inside -20..200 K.
    after = rows.t_s > 60.0
    assert np.all((rows.theta_k[after] >= -20.0) & (rows.theta_k[after] <= 200.0))


@pytest.mark.parametrize(("ppm", "locked"), [(0.0, True), (5.0, False), (30.0, False)])
def test_a_sample_clock_locked_to_the_mains_is_told_and_widens_the_sd(
    ppm: float, locked: bool
) -> None:
    # With a choke no interval is without current, so the locked ripple's aliasing stays.
    sim = _run(0.15, ppm, 420.0)
    est = DriveEstimator(MotorParameters(), EstimatorSettings())
    for lo in range(0, sim.t.size, 1000):  # 1 s batches, as a gateway sends them
        rows = est.process(sim.t[lo:lo + 1000], sim.va[lo:lo + 1000], sim.ia[lo:lo + 1000],
                           every_s=1.0)  # fmt: skip
    assert est.sampling_locked is locked
    assert any("locked to the converter's ripple" in w for w in est.sampling_warnings) is locked
    filter_sd = float(np.sqrt(rows.var_theta_k2[-1]))
    ra0_only = 250.0 * 0.05 * (1.0 + 0.004 * float(rows.theta_k[-1]))  # K
    expected = np.hypot(filter_sd, np.hypot(ra0_only, 0.5 * ra0_only if locked else 0.0))
    assert float(rows.temperature_sd_k[-1]) == pytest.approx(expected, rel=1e-9)
