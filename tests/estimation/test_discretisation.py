"""Model.md §9: with interval-mean samples the discretisation decides the accuracy."""

import numpy as np
import pytest

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.estimation.settings import PAPER_TUNING, EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun, synthetic_run


@pytest.fixture(scope="module")
def heating_run(paper_motor: MotorParameters) -> SyntheticRun:
    """20 min from cold at 1 kHz: the motor warms by ~12 K."""
    return synthetic_run(paper_motor, 1200.0, noise_seed=7)


def _errors(motor: MotorParameters, run: SyntheticRun, discretisation: str, after_s: float):
    # The paper's 3-state filter and tuning: the discretisation is what varies.
    settings = EstimatorSettings(**PAPER_TUNING, discretisation=discretisation)
    est = DriveEstimator(motor, settings)
    out = est.process(run.t, run.va, run.ia, every_s=1.0)
    truth = run.truth[np.searchsorted(run.t, out.t_s - 1e-9)]
    keep = out.t_s > after_s
    theta_rms = float(np.sqrt(np.mean((out.theta_k[keep] - truth[keep, 2]) ** 2)))
    speed_rms = float(np.sqrt(np.mean((out.omega_rad_s[keep] / truth[keep, 1] - 1.0) ** 2)))
    return theta_rms, speed_rms


def test_default_is_crank_nicolson() -> None:
    assert EstimatorSettings().discretisation == "crank_nicolson"


def test_zoh_on_interval_means_biases_temperature(
    paper_motor: MotorParameters, short_run: SyntheticRun
) -> None:
    theta_rms, _ = _errors(paper_motor, short_run, "zoh", after_s=5.0)
    assert theta_rms > 10.0  # K: the measured failure mode the defaults avoid


def test_trapezoid_input_with_euler_is_first_order(
    paper_motor: MotorParameters, heating_run: SyntheticRun
) -> None:
    theta_rms, speed_rms = _errors(paper_motor, heating_run, "trapezoid", after_s=600.0)
    assert 2.0 < theta_rms < 8.0  # K: Euler's bias on the electrical time constant
    assert speed_rms < 0.01


def test_crank_nicolson_tracks_heating(
    paper_motor: MotorParameters, heating_run: SyntheticRun
) -> None:
    theta_rms, speed_rms = _errors(paper_motor, heating_run, "crank_nicolson", after_s=600.0)
    euler_rms, _ = _errors(paper_motor, heating_run, "trapezoid", after_s=600.0)
    assert theta_rms < 1.0  # K (0.7-0.8 measured)
    assert speed_rms < 0.0012  # (0.08-0.09 % measured)
    assert theta_rms < euler_rms / 4.0


def test_crank_nicolson_is_second_order(paper_motor: MotorParameters) -> None:
    run = synthetic_run(paper_motor, 1200.0, fs_hz=2000.0, noise_seed=7)
    theta_rms, speed_rms = _errors(paper_motor, run, "crank_nicolson", after_s=600.0)
    assert theta_rms < 0.3  # K (0.15-0.2 measured): a quarter of the 1 kHz error
    assert speed_rms < 0.0004
