"""A smooth-ripple plant: gateway-style samples from the paper's model, no converter.

Integrates the continuous model of model.md §2 with RK4 on a fine substep,
fed by ``va = Vdc + Vr sin(2 pi 100 t)`` (continuous conduction, the paper's
100 Hz ripple without firing edges), and returns interval means of ``va`` and
``ia`` stamped at each interval's end (the sample contract of model.md §9).
It has its own right-hand side (it shares parameters with the estimator, not
functions), and is the quick reference plant of the estimator's tests and
benchmarks; the thyristor drive simulator is the independent plant for
accuracy studies.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from dcmonitor.physics.parameters import MotorParameters

#: A recent epoch, s: a whole second one day before this process started. Samples stamped
#: from it stay inside the service's retention and are never "from the future", whatever
#: the calendar says (a fixed date would fall out of retention as time goes by).
RECENT_EPOCH_S = float(int(time.time()) - 86_400)


@njit(cache=True)
def _f(x, u, p):  # type: ignore[no-untyped-def]
    ra = p[0] * (1.0 + p[4] * x[2])
    return np.array(
        [
            (u - ra * x[0] - p[2] * x[1]) / p[1],
            (p[3] * x[0] - p[10] * x[1]) / p[9],
            (x[0] * x[0] * ra + p[7] * x[1] * x[1] - p[5] * (1.0 + p[6] * abs(x[1])) * x[2]) / p[8],
        ]
    )


@njit(cache=True)
def _simulate(p, n_samples, fs, sub, vdc, vr, x0):  # type: ignore[no-untyped-def]
    h = 1.0 / (fs * sub)
    x = x0.copy()
    va_mean = np.empty(n_samples)
    ia_mean = np.empty(n_samples)
    truth = np.empty((n_samples, 3))
    tt = 0.0
    w = 2.0 * np.pi * 100.0
    for k in range(n_samples):
        sv = 0.0
        si = 0.0
        for _ in range(sub):
            u0 = vdc + vr * np.sin(w * tt)
            um = vdc + vr * np.sin(w * (tt + 0.5 * h))
            u1 = vdc + vr * np.sin(w * (tt + h))
            k1 = _f(x, u0, p)
            k2 = _f(x + 0.5 * h * k1, um, p)
            k3 = _f(x + 0.5 * h * k2, um, p)
            k4 = _f(x + h * k3, u1, p)
            i0 = x[0]
            x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            sv += (u0 + 4.0 * um + u1) / 6.0  # Simpson: exact mean of the sine over a substep
            si += 0.5 * (i0 + x[0])
            tt += h
        va_mean[k] = sv / sub
        ia_mean[k] = si / sub
        truth[k] = x
    return va_mean, ia_mean, truth


@dataclass(frozen=True)
class SyntheticRun:
    """Samples (t s, va V, ia A) and the true state at each stamp."""

    t: NDArray[np.float64]
    va: NDArray[np.float64]
    ia: NDArray[np.float64]
    truth: NDArray[np.float64]  # (N, 3) true [ia (A), omega (rad/s), theta (K)]

    def batch(self, seq: int, n: int = 1000, t0_s: float = RECENT_EPOCH_S) -> dict[str, object]:
        """Samples ``seq*n .. (seq+1)*n`` as an API v1 batch, the run shifted to ``t0_s`` (s)."""
        sl = slice(seq * n, (seq + 1) * n)
        dt = float(self.t[1] - self.t[0])
        return {"seq": seq, "t0": t0_s + float(self.t[sl][0]), "dt": dt,
                "va": self.va[sl].tolist(), "ia": self.ia[sl].tolist()}  # fmt: skip


def synthetic_run(
    motor: MotorParameters,
    duration_s: float,
    fs_hz: float = 1000.0,
    vdc_v: float = 100.0,
    ripple_v: float = 60.0,
    x0: tuple[float, float, float] = (0.0, 0.0, 0.0),
    noise_seed: int | None = None,
    substeps: int = 10,
) -> SyntheticRun:
    """Simulate ``duration_s`` at ``fs_hz`` from ``x0 = (ia A, omega rad/s, theta K)``.

    ``noise_seed`` adds the front end's noise (0.5 V, 0.05 A standard deviation).
    """
    n = int(round(duration_s * fs_hz))
    m = motor
    p = np.array([m.Ra0, m.La, m.ke, m.kt, m.alpha, m.k0, m.kT, m.k_ir, m.H, m.J, m.b])
    va, ia, truth = _simulate(p, n, fs_hz, substeps, vdc_v, ripple_v, np.array(x0, dtype=float))
    if noise_seed is not None:
        rng = np.random.default_rng(noise_seed)
        va = va + rng.normal(0.0, 0.5, n)
        ia = ia + rng.normal(0.0, 0.05, n)
    t = np.arange(1, n + 1) / fs_hz
    return SyntheticRun(t, va, ia, truth)
