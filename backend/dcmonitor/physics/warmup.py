"""How fast a winding warms in its first minutes: a typical two-node split of the thermal model.

The single-node model of model.md §2 lumps winding and iron into one
capacity ``H``; in the first minutes of a run the copper heats only the
winding, a fraction of ``H``, so the winding warms several times faster
than the single node says. Where that matters (a cold-resistance
calibration reads the first minutes) this module splits the nominal model
into a typical two-node network, without asking the user for more
parameters:

    Hw dtw/dt = P_cu(tw) - G (tw - tc)                    winding, share s of H
    Hc dtc/dt = k_ir w^2 + G (tw - tc) - kc (1 + kT |w|) tc    core, the rest of H

with ``s = WINDING_SHARE``, ``G = WINDING_COUPLING * k0`` and ``kc`` chosen
so that the winding's steady rise at the run's own operating point (its RMS
current and mean speed) equals the single node's: the two models agree in
steady state and differ only in how they get there. Rises in K, powers in W,
times in s.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]

#: The winding's share of the armature's thermal capacity (typical 0.25-0.5).
WINDING_SHARE = 0.35
#: Winding-to-core conductance as a multiple of the heat transfer at rest k0 (typical 8-23).
WINDING_COUPLING = 13.9


def winding_rise_k(
    motor: MotorParameters,
    t_s: FloatArray,
    current_rms_a: FloatArray,
    speed_rad_s: FloatArray,
    *,
    t0_s: float,
) -> FloatArray:
    """Winding rise of the typical two-node model from a cold start at ``t0_s``, K.

    Parameters
    ----------
    motor : the nominal motor (``Ra0`` at ambient).
    t_s : (N,) end times of the intervals, s, increasing, after ``t0_s``.
    current_rms_a, speed_rad_s : (N,) the interval's RMS current (A) and mean speed (rad/s).
    t0_s : the cold start, s.

    Raises
    ------
    ValueError
        If the operating point has no steady state (thermal runaway) or no loss.

    Examples
    --------
    >>> m = MotorParameters()
    >>> t = np.arange(1.0, 121.0)
    >>> rise = winding_rise_k(m, t, np.full(120, 7.75), np.full(120, 86.0), t0_s=0.0)
    >>> 1.5 < float(rise[-1]) < 4.0   # the single node says 1.2 K after 120 s
    True
    """
    m = motor
    hw = WINDING_SHARE * m.H
    hc = (1.0 - WINDING_SHARE) * m.H
    g = WINDING_COUPLING * m.k0
    i = float(np.sqrt(np.mean(np.square(current_rms_a))))
    w = float(np.mean(np.abs(speed_rad_s)))
    fan = 1.0 + m.kT * abs(w)
    theta = (i * i * m.Ra0 + m.k_ir * w * w) / (m.k0 * fan - i * i * m.Ra0 * m.alpha)
    p_cu = i * i * m.Ra0 * (1.0 + m.alpha * theta)
    core = theta - p_cu / g
    if not (math.isfinite(core) and core > 0.0):
        raise ValueError("current_rms_a: no steady state to match the two-node model to")
    kc = (p_cu + m.k_ir * w * w) / (core * fan)
    tw = tc = 0.0
    t_prev = t0_s
    out = np.empty(t_s.shape[0])
    # Forward Euler on <= 1 s substeps: the fastest time constant is Hw/G, about 100 s.
    for k in range(t_s.shape[0]):
        dt = float(t_s[k]) - t_prev
        t_prev = float(t_s[k])
        n = max(1, math.ceil(dt))
        h = dt / n
        i2 = float(current_rms_a[k]) ** 2
        ww = float(speed_rad_s[k])
        for _ in range(n):
            q = g * (tw - tc)
            tw += h * (i2 * m.Ra0 * (1.0 + m.alpha * tw) - q) / hw
            tc += h * (m.k_ir * ww * ww + q - kc * (1.0 + m.kT * abs(ww)) * tc) / hc
        out[k] = tw
    return out
