"""Slow, obviously right references for the EKF kernel (used by tests and benchmarks).

- :func:`run_reference`: the algorithm of :mod:`dcmonitor.estimation.kernel`
  written with numpy matrices and :mod:`dcmonitor.physics.model`, one step at a
  time, for every discretisation (no gap or clipping handling: the caller keeps
  steps short and samples trusted).
- :func:`discrete_step`: the reference's state transition and its Jacobian ``F``.
- :func:`run_filterpy`: filterpy's ``ExtendedKalmanFilter`` driven the same way
  with the paper's forward-Euler ZOH prediction (eqn. 5).

Both return the state after every sample, ``(N, n)``, in the kernel's units.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray

from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.model import jacobian, model_rhs
from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]


def _initial(
    settings: EstimatorSettings, x0: FloatArray | None, ia0: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Initial state (the first sample's current taken as measured), P(0) and Qc."""
    n = settings.states
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=np.float64).copy()
    if n == 5 and x0 is None:
        x[4] = 1.0
    x[0] = ia0
    p0 = np.diag(np.array(settings.initial_variances(), dtype=np.float64))
    return x, p0, np.diag(np.array(settings.process_noise(), dtype=np.float64))


def discrete_step(
    x: FloatArray, u: float, h: float, motor: MotorParameters, discretisation: str
) -> tuple[FloatArray, FloatArray]:
    """One prediction step: ``(x-, F)`` with ``F = d x- / d x``.

    Forward Euler, ``x- = x + h f(x, u)``, ``F = I + h A``; for
    ``crank_nicolson`` the current row solves the implicit trapezoidal rule
    ``ia- = ia + (h/2) (g(ia) + g(ia-))`` with
    ``g(i) = lam (u - Ra(theta) i - ke omega)/La`` (``lam`` = 1 below 5 states).
    """
    n = x.shape[0]
    xn = x + h * model_rhs(x, u, motor)
    f = np.eye(n) + h * jacobian(x, motor, u)
    if discretisation == "crank_nicolson":
        lam = float(x[4]) if n == 5 else 1.0
        a = lam * motor.resistance_ohm(float(x[2])) / motor.La
        b = lam * (u - motor.ke * x[1]) / motor.La
        d = 1.0 + 0.5 * h * a
        xn[0] = (x[0] + 0.5 * h * (-a * x[0] + 2.0 * b)) / d
        da_dtheta = lam * motor.Ra0 * motor.alpha / motor.La
        f[0, :] = 0.0
        f[0, 0] = (1.0 - 0.5 * h * a) / d
        f[0, 1] = -h * lam * motor.ke / motor.La / d
        # d/dtheta of N/D with N = ia (1 - a h/2) + h b and D = 1 + a h/2
        f[0, 2] = -0.5 * h * da_dtheta * (x[0] + xn[0]) / d
        if n == 5:  # a and b are proportional to lam: d/dlam of N/D
            f[0, 4] = (h * b - 0.5 * h * a * (x[0] + xn[0])) / (lam * d)
    return xn, f


def run_reference(
    t: FloatArray,
    va: FloatArray,
    ia: FloatArray,
    motor: MotorParameters,
    settings: EstimatorSettings,
    x0: FloatArray | None = None,
) -> FloatArray:
    """Textbook EKF, one numpy step per sample; returns the state after each sample."""
    x, p, qc = _initial(settings, x0, ia[0])
    n = x.shape[0]
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    eye = np.eye(n)
    states = np.empty((t.size, n))
    states[0] = x
    for k in range(1, t.size):
        h = t[k] - t[k - 1]
        u = va[k - 1] if settings.discretisation == "zoh" else 0.5 * (va[k - 1] + va[k])
        x, f = discrete_step(x, u, h, motor, settings.discretisation)
        p = f @ p @ f.T + qc * h
        r = settings.r_current_a2_s / h
        s = (c @ p @ c.T)[0, 0] + r
        gain = (p @ c.T)[:, 0] / s
        x = x + gain * (ia[k] - x[0])
        i_kc = eye - np.outer(gain, c[0])
        p = i_kc @ p @ i_kc.T + r * np.outer(gain, gain)  # Joseph form
        p = 0.5 * (p + p.T)
        states[k] = x
    return states


class _EulerEKF(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy EKF whose prediction is the model's forward-Euler step with ZOH input."""

    def __init__(self, motor: MotorParameters, n: int) -> None:
        super().__init__(dim_x=n, dim_z=1)
        self.motor = motor
        self.h = 0.0

    def predict_x(self, u: float = 0.0) -> None:
        x: FloatArray = self.x[:, 0]  # type: ignore[has-type]
        self.x = (x + self.h * model_rhs(x, u, self.motor)).reshape(-1, 1)


def run_filterpy(
    t: FloatArray,
    va: FloatArray,
    ia: FloatArray,
    motor: MotorParameters,
    settings: EstimatorSettings,
    x0: FloatArray | None = None,
) -> FloatArray:
    """filterpy's ``ExtendedKalmanFilter`` with ZOH input; the state after each sample."""
    x, p, qc = _initial(settings, x0, ia[0])
    n = x.shape[0]
    ekf = _EulerEKF(motor, n)
    ekf.x = x.reshape(-1, 1)
    ekf.P = p
    states = np.empty((t.size, n))
    states[0] = x

    def h_jacobian(_x: FloatArray) -> FloatArray:
        hj = np.zeros((1, n))
        hj[0, 0] = 1.0
        return hj

    def h_x(state: FloatArray) -> FloatArray:
        return state[:1]

    for k in range(1, t.size):
        h = t[k] - t[k - 1]
        ekf.h = h
        ekf.F = np.eye(n) + h * jacobian(ekf.x[:, 0], motor, va[k - 1])
        ekf.Q = qc * h
        ekf.predict(u=va[k - 1])
        ekf.update(np.array([[ia[k]]]), h_jacobian, h_x, R=settings.r_current_a2_s / h)
        states[k] = ekf.x[:, 0]
    return states
