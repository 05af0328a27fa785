"""Cold-start calibration of the cold resistance, against the thyristor drive simulator."""

import numpy as np
import pytest

from dcmonitor.estimation.calibration import calibrate_cold_start
from dcmonitor.estimation.estimator import DriveEstimator, InvalidSamplesError
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import Converter, PlantParameters
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import Simulation, simulate

CONFIGURED = MotorParameters()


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
    cal = calibrate_cold_start(CONFIGURED, EstimatorSettings(), s.t, s.va, s.ia)
    assert cal.ratio == pytest.approx(1.06, abs=0.005)
    assert cal.motor.Ra0 == pytest.approx(3.43 * cal.ratio)
    assert cal.rows_used == 270  # 300 s window less 30 s of settling
    assert 3.0 < cal.model_rise_k < 8.0  # the winding warmed a little meanwhile


def test_calibrated_motor_reads_the_true_temperature(resistance_off: Simulation) -> None:
    s = resistance_off
    cal = calibrate_cold_start(CONFIGURED, EstimatorSettings(), s.t, s.va, s.ia)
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
    assert cal.ratio == pytest.approx(1.06, abs=0.005)


def test_calibration_refuses_a_warm_motor() -> None:
    # "Cold" start declared on a motor 40 K above ambient: ~16 % too much resistance.
    plant = PlantParameters(converter=Converter(choke_h=0.15))
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    s = simulate(plant, segs, 300.0, initial_rise_k=40.0)
    with pytest.raises(InvalidSamplesError, match=r"^Ra0: the cold start reads 1\.1"):
        calibrate_cold_start(CONFIGURED, EstimatorSettings(), s.t, s.va, s.ia)
