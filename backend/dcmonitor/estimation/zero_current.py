"""What intervals without current tell the EKF: the EMF, and the DC resistance (numba).

When no current flows, the armature's terminal voltage is its EMF, ``va = ke omega``,
whatever the converter (a thyristor bridge blocking in discontinuous conduction, a
chopper whose current has decayed, a drive switched off with the motor turning). The
samples are interval means, so an interval is *blocked* when the means of it and of its
two neighbours are all below ``zero_a`` (a mean near zero alone may hide a sliver of
conduction at one end, a few A for a tenth of a millisecond, which moves the voltage by
tens of volts): its voltage is then an EMF reading of variance ``r_emf`` (V^2), and
corrects the speed directly (:func:`emf_update`).

Between two blocked intervals the current starts and ends at zero, so the armature
equation integrates exactly, whatever happened in between::

    sum(va) = R sum(ia) + sum(e)         (over the samples after one blocked interval
                                          up to and including the next)

With the EMF ``e`` read in the blocked intervals of that span (at most ``DC_MAX_GAP_S``
apart, so that the speed is seen all through it, and steady), this is
the DC resistance ``R = (sum(va) - n mean(e)) / sum(ia)``: no inductance, no ripple and
no ``ke`` enters it. The ripple the filter otherwise reads the resistance from is aliased
where the sample clock is locked to the mains (1 kHz, 20 samples a period: harmonics 9
and 11 fold onto the 100 Hz ripple), several per cent off; the DC resistance is not.
:func:`dc_window` closes such a span at a blocked interval, once it is ``window_s`` long,
and corrects the temperature with it (:func:`temperature_update`).

Units: V, A, s, rad/s, K, ohm.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dcmonitor.estimation.layout import (
    ALPHA,
    DCR_N,
    DCR_NE,
    DCR_SE,
    DCR_SE2,
    DCR_SI,
    DCR_SV,
    DCR_T0,
    DCR_TL,
    RA0,
)

#: Least variance of a DC-resistance reading of the temperature, K^2: the sums' own noise
#: is far smaller, but the EMF is read only in the blocked intervals of the span.
DC_FLOOR_K2 = 0.25
#: Least mean current over a span for its DC resistance to be read, A (below it the
#: resistance drop is too small against the EMF's noise).
DC_MIN_CURRENT_A = 1.0
#: Least number of EMF readings in a span.
DC_MIN_READINGS = 5
#: An EMF reading further than this many standard deviations of its innovation from the
#: filter's own EMF is not used.
EMF_GATE_SIGMAS = 5.0
#: Longest time between two blocked intervals of a span, s: the EMF must be read all
#: through it (five periods of a 100 Hz ripple), or the speed may have changed unseen.
DC_MAX_GAP_S = 0.05


@njit(cache=True, error_model="numpy")
def _scalar_update(x, pm, n, idx, gain, y, r):  # type: ignore[no-untyped-def]
    """Correct ``x`` and ``pm`` (first ``n`` states) with a reading of ``gain * x[idx]`` whose
    innovation is ``y`` and variance ``r``, in Joseph form (symmetric, positive)."""
    s = gain * gain * pm[idx, idx] + r
    k = np.empty(n)
    for i in range(n):
        k[i] = pm[i, idx] * gain / s
    for i in range(n):
        x[i] += k[i] * y
    a = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            a[i, j] = pm[i, j] - k[i] * gain * pm[idx, j]
    for i in range(n):
        for j in range(i + 1):
            v = a[i, j] - a[i, idx] * gain * k[j] + r * k[i] * k[j]
            w = a[j, i] - a[j, idx] * gain * k[i] + r * k[j] * k[i]
            pm[i, j] = pm[j, i] = 0.5 * (v + w)


@njit(cache=True, error_model="numpy")
def emf_update(x, pm, n, ke, z, r_emf):  # type: ignore[no-untyped-def]
    """Correct with the EMF reading ``z = ke omega`` (V) of a blocked interval, unless it
    lies beyond ``EMF_GATE_SIGMAS`` of what the filter expects: a current channel that
    reads zero while current flows (lost, or a broken wire) makes the full converter
    voltage look like an EMF, and the data-quality checks hold such samples within a
    window; they must not drag the speed there first. Returns whether it corrected."""
    y = z - ke * x[1]
    if y * y > EMF_GATE_SIGMAS * EMF_GATE_SIGMAS * (ke * ke * pm[1, 1] + r_emf):
        return False
    _scalar_update(x, pm, n, 1, ke, y, r_emf)
    return True


@njit(cache=True, error_model="numpy")
def temperature_update(x, pm, n, theta_k, r_k2, lo, hi):  # type: ignore[no-untyped-def]
    """Correct with a reading ``theta_k`` (K) of the temperature, variance ``r_k2`` (K^2),
    keeping it within ``lo..hi`` K."""
    _scalar_update(x, pm, n, 2, 1.0, theta_k - x[2], r_k2)
    x[2] = min(max(x[2], lo), hi)


@njit(cache=True, error_model="numpy")
def dc_reset(carry, t):  # type: ignore[no-untyped-def]
    """Start a new span after the blocked interval ending at ``t`` s."""
    carry[DCR_SV] = 0.0
    carry[DCR_SI] = 0.0
    carry[DCR_N] = 0.0
    carry[DCR_SE] = 0.0
    carry[DCR_SE2] = 0.0
    carry[DCR_NE] = 0.0
    carry[DCR_T0] = t
    carry[DCR_TL] = t


@njit(cache=True, error_model="numpy")
def dc_add(carry, v, i):  # type: ignore[no-untyped-def]
    """Add a sample (V, A) to the span (only while one is open, after a blocked interval)."""
    if carry[DCR_T0] > 0.0:
        carry[DCR_SV] += v
        carry[DCR_SI] += i
        carry[DCR_N] += 1.0


@njit(cache=True, error_model="numpy")
def dc_window(x, pm, n, p, carry, t_blocked, v_blocked, window_s, lo, hi):  # type: ignore[no-untyped-def]
    """The interval ending at ``t_blocked`` (s, voltage ``v_blocked`` V, already in the span)
    was blocked: count its EMF, and once the span is ``window_s`` long close it, correct the
    temperature with its DC resistance, and open the next. A span whose blocked intervals
    are more than ``DC_MAX_GAP_S`` apart is dropped, and the next opens here. Returns
    whether it corrected."""
    used = False
    if carry[DCR_T0] > 0.0 and t_blocked - carry[DCR_TL] <= DC_MAX_GAP_S:
        carry[DCR_TL] = t_blocked
        carry[DCR_SE] += v_blocked
        carry[DCR_SE2] += v_blocked * v_blocked
        carry[DCR_NE] += 1.0
        if t_blocked - carry[DCR_T0] < window_s:
            return False
        m = carry[DCR_N]
        ne = carry[DCR_NE]
        si = carry[DCR_SI]
        if ne >= DC_MIN_READINGS and abs(si) >= DC_MIN_CURRENT_A * m:
            e = carry[DCR_SE] / ne
            var_e = max(carry[DCR_SE2] / ne - e * e, 0.0) / (ne - 1.0)
            r = (carry[DCR_SV] - m * e) / si
            scale = 1.0 / (p[RA0] * p[ALPHA])  # K per ohm
            theta = (r / p[RA0] - 1.0) / p[ALPHA]
            sd_r = m * math.sqrt(var_e) / abs(si)
            var_theta = (sd_r * scale) ** 2 + DC_FLOOR_K2
            if math.isfinite(theta) and lo < theta < hi:
                temperature_update(x, pm, n, theta, var_theta, lo, hi)
                used = True
    dc_reset(carry, t_blocked)
    return used
