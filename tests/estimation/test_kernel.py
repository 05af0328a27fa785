"""The numba kernel against the slow references, on 10^4 noisy interval-mean samples."""

import numpy as np
import pytest

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.estimation.reference import discrete_step, run_filterpy, run_reference
from dcmonitor.estimation.results import Estimates
from dcmonitor.estimation.settings import PAPER_TUNING, EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun


def _states(out: Estimates, n: int) -> np.ndarray:
    cols = [out.ia_hat_a, out.omega_rad_s, out.theta_k, out.load_torque_nm, out.inductance_ratio]
    return np.column_stack(cols[:n])


def _max_relative_error(a: np.ndarray, b: np.ndarray) -> float:
    # Relative to each state's scale over the run, so near-zero crossings do not divide by ~0.
    scale = np.max(np.abs(b), axis=0)
    return float(np.max(np.abs(a - b) / scale))


@pytest.mark.parametrize("states", [3, 5])
def test_zoh_kernel_agrees_with_filterpy(
    paper_motor: MotorParameters, short_run: SyntheticRun, states: int
) -> None:
    settings = EstimatorSettings(**{**PAPER_TUNING, "states": states}, discretisation="zoh")
    out = DriveEstimator(paper_motor, settings).process(short_run.t, short_run.va, short_run.ia)
    expected = run_filterpy(short_run.t, short_run.va, short_run.ia, paper_motor, settings)
    assert len(out) == 10_000
    assert _max_relative_error(_states(out, states), expected) < 1e-9


@pytest.mark.parametrize("states", [3, 4, 5])
@pytest.mark.parametrize("discretisation", ["crank_nicolson", "trapezoid", "zoh"])
def test_kernel_agrees_with_reference(
    paper_motor: MotorParameters, short_run: SyntheticRun, states: int, discretisation: str
) -> None:
    settings = EstimatorSettings(states=states, discretisation=discretisation)  # type: ignore[arg-type]
    out = DriveEstimator(paper_motor, settings).process(short_run.t, short_run.va, short_run.ia)
    expected = run_reference(short_run.t, short_run.va, short_run.ia, paper_motor, settings)
    assert _max_relative_error(_states(out, states), expected) < 1e-9


def test_covariance_stays_symmetric_positive_definite(
    paper_motor: MotorParameters, short_run: SyntheticRun
) -> None:
    est = DriveEstimator(paper_motor, EstimatorSettings(states=4))
    est.process(short_run.t, short_run.va, short_run.ia)
    p = est.covariance
    np.testing.assert_array_equal(p, p.T)
    assert np.all(np.linalg.eigvalsh(p) > 0.0)


def test_nonuniform_intervals_agree_with_reference(paper_motor: MotorParameters) -> None:
    from dcmonitor.simulation.ripple_plant import synthetic_run

    run = synthetic_run(paper_motor, 4.0, fs_hz=2000.0, noise_seed=3)
    keep = np.sort(np.random.default_rng(5).choice(run.t.size, size=5000, replace=False))
    t, va, ia = run.t[keep], run.va[keep], run.ia[keep]
    settings = EstimatorSettings()
    out = DriveEstimator(paper_motor, settings).process(t, va, ia)
    expected = run_reference(t, va, ia, paper_motor, settings)
    assert _max_relative_error(_states(out, settings.states), expected) < 1e-9


@pytest.mark.parametrize("discretisation", ["crank_nicolson", "trapezoid"])
@pytest.mark.parametrize(
    "x",
    [[7.75, 86.0, 51.96], [-2.0, 30.0, 5.0], [3.0, 50.0, 20.0, 1.5], [3.0, 50.0, 20.0, 1.5, 0.8]],
)
def test_transition_jacobian_matches_central_differences(
    paper_motor: MotorParameters, discretisation: str, x: list[float]
) -> None:
    xa = np.array(x)
    _, f = discrete_step(xa, 120.0, 1e-3, paper_motor, discretisation)
    numeric = np.empty_like(f)
    for j in range(xa.size):
        d = 1e-3 * max(1.0, abs(xa[j]))  # the map is near-polynomial: truncation is tiny
        e = np.zeros_like(xa)
        e[j] = d
        plus, _ = discrete_step(xa + e, 120.0, 1e-3, paper_motor, discretisation)
        minus, _ = discrete_step(xa - e, 120.0, 1e-3, paper_motor, discretisation)
        # Differences of the increments x- - x: the states themselves would cancel digits.
        numeric[:, j] = ((plus - (xa + e)) - (minus - (xa - e))) / (2 * d)
    np.testing.assert_allclose(f - np.eye(xa.size), numeric, rtol=1e-6, atol=1e-12)
