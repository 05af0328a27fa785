"""Cold-start calibration of the cold resistance, against the thyristor drive simulator."""

import re

import numpy as np
import pytest

from dcmonitor.estimation.calibration import CalibrationRefused, calibrate_cold_start
from dcmonitor.estimation.estimator import DriveEstimator, InvalidSamplesError
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import Chopper, Converter, PlantParameters
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import Simulation, simulate

CONFIGURED = MotorParameters()
#: The configured Ra0 stated as a nameplate's, to 6 %: the reading then stands nearly alone.
PLATE = EstimatorSettings(ra0_relative_sd=0.06)


@pytest.fixture(scope="module")
def resistance_off() -> Simulation:
    """Full load from cold on a motor whose cold resistance is 6 % above the nameplate's."""
    plant = PlantParameters(
        motor=MotorParameters(Ra0=3.43 * 1.06), converter=Converter(choke_h=0.15)
    )
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    return simulate(plant, segs, 300.0)


def test_calibration_recovers_the_cold_resistance(resistance_off: Simulation) -> None:
    s = resistance_off
    cal = calibrate_cold_start(CONFIGURED, PLATE, s.t, s.va, s.ia)
    assert cal.reading_ratio == pytest.approx(1.06, abs=0.005)
    assert cal.ratio == pytest.approx(1.06, abs=0.005)
    assert cal.motor.Ra0 == pytest.approx(3.43 * cal.ratio)
    assert cal.rows_used == 270  # 300 s window less 30 s of settling
    assert 3.0 < cal.model_rise_k < 8.0  # the winding warmed a little meanwhile
    # A thyristor drive with a choke shows its resistance: read to better than 1 %.
    assert 0.005 <= cal.reading_sd < 0.01
    assert cal.ra0_relative_sd < cal.reading_sd


def test_the_reading_is_weighed_against_the_configured_uncertainty(
    resistance_off: Simulation,
) -> None:
    """A datasheet value stated to 2 % pulls a 6 % reading back by its weight: the result
    lies between them, surer than either (inverse-variance weights)."""
    s = resistance_off
    datasheet = EstimatorSettings(ra0_relative_sd=0.02)
    cal = calibrate_cold_start(CONFIGURED, datasheet, s.t, s.va, s.ia)
    w_read, w_prior = cal.reading_sd**-2, 0.02**-2
    expected = (w_read * cal.reading_ratio + w_prior) / (w_read + w_prior)
    assert 1.0 < cal.ratio < cal.reading_ratio
    assert cal.ratio == pytest.approx(expected, rel=1e-12)
    assert cal.ra0_relative_sd == pytest.approx((w_read + w_prior) ** -0.5, rel=1e-12)


def test_calibrated_motor_reads_the_true_temperature(resistance_off: Simulation) -> None:
    s = resistance_off
    cal = calibrate_cold_start(CONFIGURED, PLATE, s.t, s.va, s.ia)
    truth = s.truth_column("theta_w")
    for motor, low, high in [(CONFIGURED, 5.0, 25.0), (cal.motor, 0.0, 1.0)]:
        out = DriveEstimator(motor).process(s.t, s.va, s.ia, every_s=1.0)
        err = np.abs(np.mean(out.theta_k[-60:] - truth[-60:]))
        assert low <= err < high  # uncalibrated heads for 15 K off (6 % of Ra0); calibrated < 1 K


def test_calibration_needs_running_with_current() -> None:
    t = np.arange(1, 200_001) * 1e-3
    with pytest.raises(InvalidSamplesError, match=r"^window_s: 0 s of observed running"):
        calibrate_cold_start(CONFIGURED, EstimatorSettings(), t, np.zeros(t.size), np.zeros(t.size))


def test_calibration_starts_when_the_drive_does() -> None:
    # Declared cold, then 90 s idle before the drive starts: the window waits for current.
    plant = PlantParameters(
        motor=MotorParameters(Ra0=3.43 * 1.06), converter=Converter(choke_h=0.15)
    )
    segs = [
        Segment(0.0, enabled=False),
        Segment(90.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S),
    ]
    s = simulate(plant, segs, 400.0)
    cal = calibrate_cold_start(CONFIGURED, EstimatorSettings(), s.t, s.va, s.ia)
    assert cal.reading_ratio == pytest.approx(1.06, abs=0.005)


def _warm(rise_k: float) -> Simulation:
    plant = PlantParameters(converter=Converter(choke_h=0.15))
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    return simulate(plant, segs, 300.0, initial_rise_k=rise_k)


def test_calibration_refuses_what_no_cold_winding_of_the_motor_reads() -> None:
    # "Cold" start declared on a motor 50 K above ambient: ~20 % too much resistance, 3.6 sd
    # of the datasheet's 5 %.
    s = _warm(50.0)
    with pytest.raises(CalibrationRefused, match=r"^Ra0: the cold start reads 1\.(19|2)") as e:
        calibrate_cold_start(CONFIGURED, EstimatorSettings(), s.t, s.va, s.ia)
    assert re.search(r"about \+(4[5-9]|5\d) K, if Ra0 is as configured", str(e.value))


@pytest.mark.parametrize(("prior_sd", "refused"), [(0.02, True), (0.05, False)])
def test_the_gate_is_the_configured_uncertainty(prior_sd: float, refused: bool) -> None:
    """40 K warm reads ~16 %: 7 sd of a Ra0 known to 2 %, refused; 3 sd of a datasheet's
    5 %, which a cold motor of the type can read, so only the evidence that the motor was
    cold (not the reading) protects a warm one."""
    s = _warm(40.0)
    settings = EstimatorSettings(ra0_relative_sd=prior_sd)
    if refused:
        with pytest.raises(CalibrationRefused):
            calibrate_cold_start(CONFIGURED, settings, s.t, s.va, s.ia)
    else:
        cal = calibrate_cold_start(CONFIGURED, settings, s.t, s.va, s.ia)
        assert 1.13 < cal.reading_ratio < 1.17


def test_a_chopper_hides_its_resistance_and_the_reading_says_so() -> None:
    """A 5 kHz chopper sampled as 1 kHz means leaves no ripple to read the resistance from:
    the window's reading is unsure by several per cent, and a datasheet value moves little."""
    plant = PlantParameters(motor=MotorParameters(Ra0=3.43 * 1.06),
                            converter=Chopper(carrier_hz=5000.0))  # fmt: skip
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    s = simulate(plant, segs, 300.0)
    cal = calibrate_cold_start(CONFIGURED, EstimatorSettings(ra0_relative_sd=0.02), s.t, s.va,
                               s.ia)  # fmt: skip
    assert cal.reading_sd > 0.02
    assert abs(cal.ratio - 1.0) < 0.5 * abs(cal.reading_ratio - 1.0) + 0.005
    assert cal.ra0_relative_sd > 0.01  # surer than the datasheet alone, but not much
