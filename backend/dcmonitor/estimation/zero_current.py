"""What intervals without current tell the EKF: the EMF, and the DC resistance (numba).

When no current flows, the armature's terminal voltage is its EMF, ``va = ke omega``,
whatever the converter (a thyristor bridge blocking in discontinuous conduction, a
chopper whose current has decayed, a drive switched off with the motor turning). The
samples are interval means, so an interval is *blocked* when the means of it and of its
two neighbours are all below ``zero_a`` and within ``zero_a`` of each other (a mean near
zero alone may hide a sliver of conduction at one end, a few A for a tenth of a
millisecond, which moves the voltage by tens of volts; three that step are a current
ramping through zero, whose ``La di/dt`` moves it by volts). Its voltage is an EMF reading
of variance ``r_emf`` (V^2), which corrects the current and speed (not the temperature:
see :func:`emf_update`), once it and the two candidates before it, each within
``DC_MAX_GAP_S`` of the next, lie within ``EMF_STEADY_V`` of each other, and so do all the
candidates of its run without current (a converter still switching around zero mean
current is not blocked: a four-quadrant chopper at light load, its current swinging both
ways within each interval, gives means of a tenth of an ampere and voltages that step by a
tenth of its DC link).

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
    DCR_LAST_T,
    DCR_N,
    DCR_NE,
    DCR_SE,
    DCR_SE2,
    DCR_SI,
    DCR_SV,
    DCR_T0,
    DCR_TL,
    KE,
    RA0,
    ZC_E1,
    ZC_E2,
    ZC_I1,
    ZC_I2,
    ZC_RUN,
    ZC_T1,
    ZC_T2,
    ZC_VMAX,
    ZC_VMIN,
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
EMF_GATE_SIGMAS = 4.0
#: Largest span of three successive EMF candidates, V. A blocked converter leaves the EMF
#: at the terminals, which moves by hundredths of a volt between blocked intervals; a
#: four-quadrant chopper switching around a current that averages zero is not blocked
#: (its current swings both ways within each interval, and the inductance drops volts
#: across the swing): its candidates scatter by tens of volts. Six times the 0.5 V noise
#: of a front end.
EMF_STEADY_V = 3.0
#: The time of a candidate forgotten, s (any real one is later).
LONG_AGO_S = -1e12
#: Longest time between two blocked intervals of a span, s: the EMF must be read all
#: through it (five periods of a 100 Hz ripple), or the speed may have changed unseen.
DC_MAX_GAP_S = 0.05


@njit(cache=True, error_model="numpy")
def _scalar_update(x, pm, n, idx, gain, y, r, slow):  # type: ignore[no-untyped-def]
    """Correct ``x`` and ``pm`` (first ``n`` states) with a reading of ``gain * x[idx]`` whose
    innovation is ``y`` and variance ``r``, in Joseph form, which holds for any gain: with
    ``slow`` false the temperature (index 2) and the inductance ratio (4) are not
    corrected by it."""
    s = gain * gain * pm[idx, idx] + r
    k = np.empty(n)
    for i in range(n):
        k[i] = pm[i, idx] * gain / s
    if not slow:
        k[2] = 0.0
        if n > 4:
            k[4] = 0.0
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
    # Current and speed (and the load torque) only: the temperature
    # and inductance are left to the DC resistance and the ripple. Through the covariance
    # of speed and temperature an EMF a volt off, as a converter still conducting around
    # zero gives, would move the temperature by kelvins where nothing corrects it again.
    _scalar_update(x, pm, n, 1, ke, y, r_emf, False)
    return True


@njit(cache=True, error_model="numpy")
def temperature_update(x, pm, n, theta_k, r_k2, lo, hi):  # type: ignore[no-untyped-def]
    """Correct with a reading ``theta_k`` (K) of the temperature, variance ``r_k2`` (K^2),
    keeping it within ``lo..hi`` K."""
    _scalar_update(x, pm, n, 2, 1.0, theta_k - x[2], r_k2, True)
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
                carry[DCR_LAST_T] = t_blocked
                used = True
    dc_reset(carry, t_blocked)
    return used


@njit(cache=True, error_model="numpy")
def zero_current_reset(carry):  # type: ignore[no-untyped-def]
    """Forget the run of samples without current, the EMF candidates and the open span (a
    gap, a hold)."""
    carry[ZC_RUN] = 0.0
    carry[ZC_T1] = LONG_AGO_S  # finite: a snapshot holds finite numbers only
    carry[ZC_T2] = LONG_AGO_S
    dc_reset(carry, 0.0)


@njit(cache=True, error_model="numpy")
def _steady(carry, t, v):  # type: ignore[no-untyped-def]
    """Whether the EMF candidate ``v`` (V) at ``t`` (s) and the two before it agree (within
    ``DC_MAX_GAP_S`` of each other in time, ``EMF_STEADY_V`` in voltage); keeps it."""
    e1, e2 = carry[ZC_E1], carry[ZC_E2]
    ok = (t - carry[ZC_T1] <= DC_MAX_GAP_S and carry[ZC_T1] - carry[ZC_T2] <= DC_MAX_GAP_S
          and max(v, e1, e2) - min(v, e1, e2) <= EMF_STEADY_V)  # fmt: skip
    carry[ZC_E2], carry[ZC_T2] = e1, carry[ZC_T1]
    carry[ZC_E1], carry[ZC_T1] = v, t
    return ok


@njit(cache=True, error_model="numpy")
def zero_current_step(  # type: ignore[no-untyped-def]
    x, pm, n, p, carry, t_prev, v_prev, vk, ik, trusted, zero_a, r_emf, window_s, lo, hi
):
    """After the filter's step to sample ``k`` (``vk`` V, ``ik`` A): if the previous
    interval (ending at ``t_prev`` s, voltage ``v_prev`` V) was blocked, read its EMF and
    count it in the DC-resistance span; then add sample ``k`` to the span."""
    zc = trusted and abs(ik) < zero_a
    run = carry[ZC_RUN]
    i1, i2 = carry[ZC_I1], carry[ZC_I2]
    carry[ZC_I2], carry[ZC_I1] = i1, ik
    # A current ramping through zero (a converter that is not blocked, reversing) is not
    # without current: three means of no current differ by the front end's noise only.
    flat = max(ik, i1, i2) - min(ik, i1, i2) <= zero_a
    if zc and run >= 2.0 and flat:
        if run == 2.0:  # the run's first candidate
            carry[ZC_VMIN] = v_prev
            carry[ZC_VMAX] = v_prev
        carry[ZC_VMIN] = min(carry[ZC_VMIN], v_prev)
        carry[ZC_VMAX] = max(carry[ZC_VMAX], v_prev)
        # A run whose candidates scatter is a converter switching around zero mean
        # current, not a blocked one: none of it is read (_steady also keeps this one).
        blocked = carry[ZC_VMAX] - carry[ZC_VMIN] <= EMF_STEADY_V
        if _steady(carry, t_prev, v_prev) and blocked:
            emf_update(x, pm, n, p[KE], v_prev, r_emf)
            dc_window(x, pm, n, p, carry, t_prev, v_prev, window_s, lo, hi)
    carry[ZC_RUN] = min(run + 1.0, 1e9) if zc else 0.0
    dc_add(carry, vk, ik if trusted else x[0])
