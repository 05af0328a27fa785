"""Carrying the EKF's state without corrections: across a gap, and while the samples are
held as implausible (numba, called by :func:`dcmonitor.estimation.kernel.ekf_run`).

Both know the drive only through the model, so the state says so in its variances:

- the temperature follows the exact single-node solution (model.md §7) of
  ``H dtheta/dt = i2 Ra0 (1 + alpha theta) + k_ir w^2 - k0 (1 + kT |w|) theta``
  at a mean square current ``i2`` (A^2) and speed ``w`` (rad/s) held constant;
- the speed (and load torque) are kept, with a variance that also covers a
  coast-down ``(w (1 - exp(-T b/J)))^2`` over the time ``T`` carried;
- the current is re-seeded from the next trusted sample.

During a hold a one-state *check filter* follows the measured current with the held
speed, temperature and inductance: its innovations tell whether the samples are
plausible again (see :mod:`.plausibility`). Units: s, A, rad/s, K, V.
"""

from __future__ import annotations

import math

from numba import njit

from dcmonitor.estimation.layout import (
    ALPHA,
    BF,
    CARRY_I2_AVG,
    CARRY_W_AVG,
    DQ_CHK_IA,
    DQ_CHK_P,
    DQ_FLAG,
    DQ_GOOD_T,
    DQ_HOLD,
    DQ_HOLD_T,
    DQ_I2_HOLD,
    DQ_NSNAP,
    DQ_PASSING,
    DQ_TH_COOL,
    DQ_W_HOLD,
    HTH,
    JM,
    K0,
    KIR,
    KTF,
    N_MAX,
    RA0,
    SNAP_I2,
    SNAP_P,
    SNAP_T,
    SNAP_W,
    SNAP_X,
)


@njit(cache=True, error_model="numpy")
def thermal_step(theta0, i2, w, p, h):  # type: ignore[no-untyped-def]
    """Exact single-node rise after ``h`` s at mean square current ``i2`` and speed ``w``."""
    aw = abs(w)
    a = i2 * p[RA0] + p[KIR] * w * w
    c = p[K0] * (1.0 + p[KTF] * aw) - i2 * p[RA0] * p[ALPHA]
    z = c * h / p[HTH]
    if abs(z) < 1e-12:
        return theta0 + a * h / p[HTH]
    # theta(h) = theta0 + (a/c - theta0) * (1 - exp(-z)), written with expm1.
    return theta0 - (a / c - theta0) * math.expm1(-z)


@njit(cache=True, error_model="numpy")
def below_runaway(i2, w, p):  # type: ignore[no-untyped-def]
    """``i2`` kept to half the mean square current at which the single node runs away."""
    if p[ALPHA] > 0.0:
        return min(i2, 0.5 * p[K0] * (1.0 + p[KTF] * abs(w)) / (p[RA0] * p[ALPHA]))
    return i2


@njit(cache=True, error_model="numpy")
def bridge_gap(x, pm, n, p, p0, qc, h, ia_k):  # type: ignore[no-untyped-def]
    """Carry the state across a gap of ``h`` s that is too long to integrate.

    What the drive did during the gap is unknown, so the state says so:

    - current: re-seeded from the new sample (its dynamics last milliseconds);
    - inductance ratio (5 states) kept, with its variance grown by ``Qc h``;
    - speed (and load torque) kept, as a speed controller would hold it, with a
      variance that also covers a coast-down, ``(omega (1 - exp(-h b/J)))^2``;
    - temperature: midway between cooling with no current and holding the mean
      square current of the gap's two ends (kept below thermal runaway), both by
      the exact single-node solution; half their spread is added as a standard
      deviation to the ``Qc h`` growth.

    Writes ``x`` and ``pm`` only if the result is finite; returns ``ok``.
    """
    th = x[2]
    w = x[1]
    i2 = below_runaway(0.5 * (x[0] * x[0] + ia_k * ia_k), w, p)
    th_hold = thermal_step(th, i2, w, p, h)
    th_cool = thermal_step(th, 0.0, w, p, h)
    spread = 0.5 * (th_hold - th_cool)
    th_new = 0.5 * (th_hold + th_cool)
    var_th = pm[2, 2] + qc[2] * h + spread * spread
    coast = w * -math.expm1(-h * p[BF] / p[JM])
    var_w = max(pm[1, 1] + qc[1] * h, p0[1]) + coast * coast
    var_tl = max(pm[3, 3] + qc[3] * h, p0[3]) if n >= 4 else 0.0
    var_lam = pm[4, 4] + qc[4] * h if n == 5 else 0.0  # the motor's inductance is the same
    if not (math.isfinite(th_new) and math.isfinite(var_th) and math.isfinite(var_w)):
        return False
    if not (math.isfinite(var_tl) and math.isfinite(var_lam)):
        return False
    x[0] = ia_k
    x[2] = th_new
    for i in range(n):
        for j in range(n):
            pm[i, j] = 0.0
    pm[0, 0] = p0[0]
    pm[1, 1] = var_w
    pm[2, 2] = var_th
    if n >= 4:
        pm[3, 3] = var_tl
    if n == 5:
        pm[4, 4] = var_lam
    return True


@njit(cache=True, error_model="numpy")
def hold_begin(x, pm, p, p0, qc, carry, base, tk, ik, trusted):  # type: ignore[no-untyped-def]
    """Start holding: go back to the last good state kept at ``carry[base:]`` (``base`` < 0:
    the present state) and carry it to ``tk`` as a prediction.

    Its temperature moves on by the single-node solution at its ~1 s mean square current
    and speed; the covariance keeps its diagonal, grown by ``Qc`` over the time carried.
    """
    if base >= 0:
        t_good = carry[base + SNAP_T]
        i2 = carry[base + SNAP_I2]
        w = carry[base + SNAP_W]
        for i in range(N_MAX):
            x[i] = carry[base + SNAP_X + i]
            for j in range(N_MAX):
                pm[i, j] = carry[base + SNAP_P + N_MAX * i + j]
    else:
        t_good = tk
        i2 = carry[CARRY_I2_AVG]
        w = carry[CARRY_W_AVG]
    dt = max(tk - t_good, 0.0)
    i2h = below_runaway(i2, w, p)
    th = x[2]
    x[2] = thermal_step(th, i2h, w, p, dt)
    for i in range(N_MAX):
        d = pm[i, i] + qc[i] * dt
        for j in range(N_MAX):
            pm[i, j] = 0.0
        pm[i, i] = d
    carry[DQ_TH_COOL] = thermal_step(th, 0.0, w, p, dt)
    carry[DQ_I2_HOLD] = i2h
    carry[DQ_W_HOLD] = w
    carry[CARRY_I2_AVG] = i2  # the operating point of the thermal limits is the good one
    carry[CARRY_W_AVG] = w
    carry[DQ_CHK_IA] = ik if trusted else x[0]
    carry[DQ_CHK_P] = p0[0]
    carry[DQ_HOLD] = 1.0
    carry[DQ_FLAG] = 0.0
    carry[DQ_PASSING] = 0.0
    carry[DQ_HOLD_T] = tk
    carry[DQ_GOOD_T] = t_good
    carry[DQ_NSNAP] = 0.0


@njit(cache=True, error_model="numpy")
def hold_step(x, pm, n, p, c, qc, p0, carry, u, h, rd, ik, trusted, implicit, gap):  # type: ignore[no-untyped-def]
    """One held step of ``h`` s: the prediction, and the check filter's correction.

    ``x`` keeps its speed, load torque, inductance ratio and current; the temperature
    follows the single node at the held operating point. The check filter predicts the
    current with the held state (``c`` as in ``kernel._coefficients``) and corrects it
    from ``ik``; a gap (``gap`` True) re-seeds it. Returns its ``(innovation,
    normalised innovation squared)``, NaN without a correction.
    """
    i2 = carry[DQ_I2_HOLD]
    wh = carry[DQ_W_HOLD]
    x[2] = thermal_step(x[2], i2, wh, p, h)
    carry[DQ_TH_COOL] = thermal_step(carry[DQ_TH_COOL], 0.0, wh, p, h)
    for i in range(1, N_MAX):
        pm[i, i] += qc[i] * h
    if gap:
        carry[DQ_CHK_IA] = ik if trusted else carry[DQ_CHK_IA]
        carry[DQ_CHK_P] = p0[0]
        return math.nan, math.nan
    ia = carry[DQ_CHK_IA]
    lam = x[4] if n == 5 else 1.0
    inv_la = c[0] * lam
    half = 0.5 * h * (c[5] + c[6] * x[2]) * inv_la
    d = 1.0 / (1.0 + implicit * half)
    f00 = (1.0 - (2.0 - implicit) * half) * d
    x0 = ia * f00 + h * inv_la * (u - c[11] * x[1]) * d
    pp = f00 * f00 * carry[DQ_CHK_P] + qc[0] * h
    if not trusted:
        carry[DQ_CHK_IA] = x0
        carry[DQ_CHK_P] = pp
        return math.nan, math.nan
    s = pp + rd
    k = pp / s
    innov = ik - x0
    ia_new = x0 + k * innov
    p_new = (1.0 - k) * (1.0 - k) * pp + k * k * rd  # Joseph form of the scalar update
    if math.isfinite(ia_new) and math.isfinite(p_new) and p_new > 0.0:
        carry[DQ_CHK_IA] = ia_new
        carry[DQ_CHK_P] = p_new
    return innov, innov * innov / s


@njit(cache=True, error_model="numpy")
def hold_end(x, pm, n, p, p0, carry, tk, ik, trusted):  # type: ignore[no-untyped-def]
    """The samples are plausible again: resume from the held state, its variances enlarged
    as after a gap (the current re-seeded, the speed allowing a coast-down over the hold,
    the temperature half the spread between holding the losses and cooling)."""
    hold_s = max(tk - carry[DQ_GOOD_T], 0.0)
    w = x[1]
    coast = w * -math.expm1(-hold_s * p[BF] / p[JM])
    spread = 0.5 * (x[2] - carry[DQ_TH_COOL])
    var_w = max(pm[1, 1], p0[1]) + coast * coast
    var_th = pm[2, 2] + spread * spread
    var_tl = max(pm[3, 3], p0[3]) if n >= 4 else 0.0
    var_lam = pm[4, 4] if n == 5 else 0.0
    x[0] = ik if trusted else carry[DQ_CHK_IA]
    for i in range(N_MAX):
        for j in range(N_MAX):
            pm[i, j] = 0.0
    pm[0, 0] = p0[0]
    pm[1, 1] = var_w
    pm[2, 2] = var_th
    pm[3, 3] = var_tl
    pm[4, 4] = var_lam
    carry[DQ_HOLD] = 0.0
    carry[DQ_FLAG] = 0.0
    carry[DQ_PASSING] = 0.0
