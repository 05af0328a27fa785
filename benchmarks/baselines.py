"""What drives use today, for the accuracy study to beat (issue 3, methods 4 and 5).

- EMF speed: ``omega = LPF((va - Ra0 * ia) / ke)`` with the cold ``Ra0``: a
  drive's "EMF feedback" (steady-state eqn. 1 of the paper).
- I^2 t thermal model: the single-node model fed with the low-pass filtered
  *mean* current (and the EMF speed for the fan), open loop from ambient,
  as a drive's motor model fed by its current-loop feedback does; and the
  same model fed with the RMS of the samples, the best an open-loop model
  can do with the same 1 kHz data.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]


@njit(cache=True)
def _lowpass(x, h, tau):  # type: ignore[no-untyped-def]
    y = np.empty_like(x)
    a = h / (tau + h)
    acc = x[0]
    for k in range(x.size):
        acc += a * (x[k] - acc)
        y[k] = acc
    return y


@njit(cache=True)
def _thermal(i_mean, w, h, ra0, alpha, k0, kt, kir, hth):  # type: ignore[no-untyped-def]
    th = np.empty_like(i_mean)
    acc = 0.0
    for k in range(i_mean.size):
        i2 = i_mean[k] * i_mean[k]
        acc += h * (i2 * ra0 * (1.0 + alpha * acc) + kir * w[k] * w[k]
                    - k0 * (1.0 + kt * abs(w[k])) * acc) / hth  # fmt: skip
        th[k] = acc
    return th


def emf_speed(va: FloatArray, ia: FloatArray, fs_hz: float, motor: MotorParameters,
              tau_s: float = 0.1) -> FloatArray:  # fmt: skip
    """Speed from the steady-state EMF with the cold resistance, low-passed, rad/s."""
    raw = (va - motor.Ra0 * ia) / motor.ke
    return _lowpass(raw, 1.0 / fs_hz, tau_s)  # type: ignore[no-any-return]


def i2t_rise(ia: FloatArray, speed: FloatArray, fs_hz: float, motor: MotorParameters,
             tau_s: float = 1.0, rms: bool = False) -> FloatArray:  # fmt: skip
    """Temperature rise of the single-node model fed with the filtered mean (or RMS) current, K."""
    if rms:
        current = np.sqrt(_lowpass(ia * ia, 1.0 / fs_hz, tau_s))
    else:
        current = _lowpass(ia, 1.0 / fs_hz, tau_s)
    m = motor
    return _thermal(current, speed, 1.0 / fs_hz, m.Ra0, m.alpha, m.k0, m.kT, m.k_ir, m.H)  # type: ignore[no-any-return]
