"""Kernel throughput: our numba EKF vs filterpy's ExtendedKalmanFilter on the same samples."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from dcmonitor.estimation import kernel as kn
from dcmonitor.estimation import layout as lay
from dcmonitor.estimation.estimator import DriveEstimator, parameter_vector, plausibility_vector
from dcmonitor.estimation.reference import run_filterpy
from dcmonitor.estimation.settings import PAPER_TUNING, EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun, synthetic_run


def best_of(repeat: int, fn: Callable[[], object]) -> float:
    """Shortest wall time of ``repeat`` calls, s."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def kernel_seconds(run: SyntheticRun, settings: EstimatorSettings, repeat: int = 3) -> float:
    """Wall time of the bare kernel over the run (decimated to 1 s rows), s."""
    motor = MotorParameters()
    n = settings.states
    p = parameter_vector(motor)
    qc = np.array(settings.process_noise())
    p0 = np.array(settings.initial_variances())
    rec = np.arange(999, run.t.size, 1000, dtype=np.int64)
    pl = plausibility_vector(settings, motor.alpha)
    mode = {"zoh": lay.ZOH, "trapezoid": lay.TRAPEZOID, "crank_nicolson": lay.CRANK_NICOLSON}[
        settings.discretisation
    ]

    def once() -> None:
        x = np.zeros(n)
        out = np.empty((rec.size, lay.N_OUT))
        kn.ekf_run(
            run.t, run.va, run.ia, x, np.diag(p0), np.zeros(lay.N_CARRY), p, qc,
            settings.r_current_a2_s, p0, mode, settings.max_step_s, np.inf,
            settings.observable_current_a, rec, out, pl,
        )  # fmt: skip

    once()  # compile / load the cache
    return best_of(repeat, once)


def wrapper_seconds(run: SyntheticRun, settings: EstimatorSettings, repeat: int = 3) -> float:
    """Wall time of DriveEstimator.process (validation included) over the run, s."""
    DriveEstimator(settings=settings).process(run.t[:10], run.va[:10], run.ia[:10])
    return best_of(
        repeat,
        lambda: DriveEstimator(settings=settings).process(run.t, run.va, run.ia, every_s=1.0),
    )


def main(n_fast: int = 3_000_000, n_filterpy: int = 20_000) -> list[tuple[str, float]]:
    motor = MotorParameters()
    run = synthetic_run(motor, n_fast / 1000.0, noise_seed=1)
    small = SyntheticRun(
        run.t[:n_filterpy], run.va[:n_filterpy], run.ia[:n_filterpy], run.truth[:n_filterpy]
    )
    zoh = EstimatorSettings(**PAPER_TUNING, discretisation="zoh")
    t_fp = best_of(1, lambda: run_filterpy(small.t, small.va, small.ia, motor, zoh))
    fp_rate = n_filterpy / t_fp
    rows: list[tuple[str, float]] = [("filterpy ExtendedKalmanFilter, 3-state ZOH", fp_rate)]
    print(f"{'configuration':55s} {'samples/s':>14s} {'x filterpy':>11s}")
    print(f"{rows[0][0]:55s} {fp_rate:14,.0f} {1.0:11.1f}")
    for label, settings in [
        ("kernel 3-state ZOH (the same filter as filterpy)", zoh),
        ("kernel 3-state Crank-Nicolson", EstimatorSettings(**PAPER_TUNING)),
        ("kernel 4-state Crank-Nicolson", EstimatorSettings(states=4)),
        ("kernel 5-state Crank-Nicolson (default)", EstimatorSettings()),
    ]:
        rate = run.t.size / kernel_seconds(run, settings)
        rows.append((label, rate))
        print(f"{label:55s} {rate:14,.0f} {rate / fp_rate:11.0f}")
    rate = run.t.size / wrapper_seconds(run, EstimatorSettings())
    rows.append(("DriveEstimator.process, default, validation included", rate))
    print(f"{rows[-1][0]:55s} {rate:14,.0f} {rate / fp_rate:11.0f}")
    return rows


if __name__ == "__main__":
    main()
