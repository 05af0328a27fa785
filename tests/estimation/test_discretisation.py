"""Model.md §9: with interval-mean samples the input discretisation decides the accuracy."""

import numpy as np

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun


def _final_errors(
    motor: MotorParameters, run: SyntheticRun, discretisation: str
) -> tuple[float, float]:
    est = DriveEstimator(motor, EstimatorSettings(discretisation=discretisation))  # type: ignore[arg-type]
    out = est.process(run.t, run.va, run.ia)
    last = slice(-1000, None)  # the final second
    theta_err = float(np.mean(out.theta_k[last] - run.truth[last, 2]))
    speed_err = float(np.mean(out.omega_rad_s[last] / run.truth[last, 1] - 1.0))
    return theta_err, speed_err


def test_trapezoid_keeps_temperature_and_speed(
    paper_motor: MotorParameters, short_run: SyntheticRun
) -> None:
    theta_err, speed_err = _final_errors(paper_motor, short_run, "trapezoid")
    assert abs(theta_err) < 1.0  # K
    assert abs(speed_err) < 0.005


def test_zoh_on_interval_means_biases_temperature(
    paper_motor: MotorParameters, short_run: SyntheticRun
) -> None:
    theta_err, _ = _final_errors(paper_motor, short_run, "zoh")
    assert abs(theta_err) > 10.0  # K: the measured failure mode the default avoids
