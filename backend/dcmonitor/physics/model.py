"""Continuous-time state-space model of the brushed DC drive (model.md §2, §4, §6).

State ``x = [ia, omega, theta]`` (A, rad/s, K above ambient) or, for the
4-state model, ``x = [ia, omega, theta, TL]`` with the load torque TL (N*m) as a
random-walk state, or, for 5 states, ``[ia, omega, theta, TL, lam]`` with the
inductance ratio ``lam = La/La_true`` (1) as a random walk too (``lam = 1``
with fewer states). Input ``u = va`` (V); output ``y = ia`` (A)::

    Ra(theta)      = Ra0 * (1 + alpha*theta)
    La  dia/dt     = lam * (va - Ra(theta)*ia - ke*omega)
    J   domega/dt  = kt*ia - b*omega - TL
    H   dtheta/dt  = ia^2*Ra(theta) + k_ir*omega^2 - k0*(1 + kT*|omega|)*theta
        dTL/dt     = 0,   dlam/dt = 0

The shaft fan cools in either direction of rotation, hence ``|omega|`` (the
paper's drive runs one way only, where this is its equation).

In the 3-state model TL is an external input (0 by default: the paper folds
its speed-proportional load into ``b``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]


def model_rhs(
    x: FloatArray, va: float, p: MotorParameters, load_torque_nm: float = 0.0
) -> FloatArray:
    """Time derivative ``f(x, u)`` of the 3- or 4-state model.

    Parameters
    ----------
    x : (3,), (4,) or (5,) array
        ``[ia (A), omega (rad/s), theta (K)]`` and, for 4 states, ``TL (N*m)``,
        for 5 also the inductance ratio ``lam`` (1).
    va : float
        Armature voltage, V.
    p : MotorParameters
    load_torque_nm : float
        Load torque for the 3-state model, N*m (ignored with 4 states).

    Returns
    -------
    (n,) array of ``[dia/dt (A/s), domega/dt (rad/s^2), dtheta/dt (K/s)(, 0(, 0))]``.
    """
    ia, omega, theta = float(x[0]), float(x[1]), float(x[2])
    tl = float(x[3]) if x.shape[0] >= 4 else load_torque_nm
    lam = float(x[4]) if x.shape[0] == 5 else 1.0
    ra = p.Ra0 * (1.0 + p.alpha * theta)
    dx = np.zeros(x.shape[0])
    dx[0] = lam * (va - ra * ia - p.ke * omega) / p.La
    dx[1] = (p.kt * ia - p.b * omega - tl) / p.J
    cool = p.k0 * (1.0 + p.kT * abs(omega))
    dx[2] = (ia * ia * ra + p.k_ir * omega * omega - cool * theta) / p.H
    return dx


def jacobian(x: FloatArray, p: MotorParameters, va: float | None = None) -> FloatArray:
    """Jacobian ``A = df/dx`` at ``x`` (paper eqn. 41; extra columns for TL and lam).

    Parameters
    ----------
    x : (3,), (4,) or (5,) array, state as in :func:`model_rhs`.
    p : MotorParameters
    va : armature voltage, V; needed for 5 states only (``df0/dlam`` depends on it).

    Returns
    -------
    (n, n) array; units are those of ``dx_i/dt`` per unit of ``x_j``.
    """
    ia, omega, theta = float(x[0]), float(x[1]), float(x[2])
    n = x.shape[0]
    lam = float(x[4]) if n == 5 else 1.0
    ra = p.Ra0 * (1.0 + p.alpha * theta)
    a = np.zeros((n, n))
    a[0, 0] = -lam * ra / p.La
    a[0, 1] = -lam * p.ke / p.La
    a[0, 2] = -lam * p.Ra0 * p.alpha * ia / p.La
    a[1, 0] = p.kt / p.J
    a[1, 1] = -p.b / p.J
    a[2, 0] = 2.0 * ia * ra / p.H
    a[2, 1] = -(p.k0 * p.kT * theta * np.sign(omega) - 2.0 * p.k_ir * omega) / p.H
    a[2, 2] = (-p.k0 * (1.0 + p.kT * abs(omega)) + ia * ia * p.Ra0 * p.alpha) / p.H
    if n >= 4:
        a[1, 3] = -1.0 / p.J
    if n == 5:
        if va is None:
            raise ValueError("va: the 5-state Jacobian needs the armature voltage")
        a[0, 4] = (va - ra * ia - p.ke * omega) / p.La
    return a


@dataclass(frozen=True)
class SteadyState:
    """A steady operating point of the model."""

    current_a: float
    speed_rad_s: float
    rise_k: float
    voltage_v: float
    load_torque_nm: float

    def state(self, n_states: int = 3) -> FloatArray:
        """State vector ``[ia, omega, theta(, TL)]`` of this operating point."""
        x = [self.current_a, self.speed_rad_s, self.rise_k, self.load_torque_nm]
        return np.array(x[:n_states], dtype=np.float64)


def steady_state(p: MotorParameters, current_a: float, load_torque_nm: float = 0.0) -> SteadyState:
    """Closed-form steady state at a constant armature current.

    Speed from the torque balance ``kt*I = b*omega + TL``; temperature rise from
    the single-node thermal balance ``theta = a/c`` with
    ``a = I^2*Ra0 + k_ir*omega^2`` and ``c = k0*(1 + kT*omega) - I^2*Ra0*alpha``;
    voltage from the armature circuit. Raises ``ValueError`` when no finite
    steady temperature exists (thermal runaway, ``c <= 0``) or ``b == 0``.
    """
    if p.b <= 0.0:
        raise ValueError("b: a steady speed needs viscous friction b > 0")
    omega = (p.kt * current_a - load_torque_nm) / p.b
    a = current_a**2 * p.Ra0 + p.k_ir * omega**2
    c = p.k0 * (1.0 + p.kT * abs(omega)) - current_a**2 * p.Ra0 * p.alpha
    if c <= 0.0:
        raise ValueError(f"current_a: {current_a} A gives thermal runaway (no steady state)")
    theta = a / c
    va = p.resistance_ohm(theta) * current_a + p.ke * omega
    return SteadyState(current_a, omega, theta, va, load_torque_nm)
