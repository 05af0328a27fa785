"""The EKF kernel: Acarnley & Al-Tayie's filter in numba (model.md §4, §6, §9).

State ``x = [ia, omega, theta]`` (A, rad/s, K above ambient), optionally
``TL`` (N*m) as a random walk, and optionally (5 states) ``lam = La/La_true``
(1), the configured armature inductance over the motor's, as a random walk:
the electrical equation becomes ``La dia/dt = lam (va - Ra ia - ke omega)``.
A 20 % error in ``La`` otherwise biases the resistance read from the ripple,
hence the temperature, by tens of kelvin. Output ``y = ia``, so
``C = [1, 0, ..., 0]``.
Each step ``k`` goes from ``t[k-1]`` to ``t[k]`` with ``h = t[k] - t[k-1]``::

    u      = va[k-1]                  (ZOH, the paper's eqn. 5)
           | (va[k-1] + va[k]) / 2    (TRAPEZOID and CRANK_NICOLSON: model.md §9)
    x-     = x + h f(x, u)            (forward Euler, the paper's eqn. 5)
    F      = I + h A(x)
    P-     = F P F^T + Qc h           (Qc: continuous process-noise densities)
    S      = P-[0,0] + Rc / h         (Rc: current-noise density, A^2*s)
    K      = P-[:,0] / S
    x      = x- + K (ia[k] - x-[0])
    P      = (I - K C) P- (I - K C)^T + K (Rc/h) K^T     (Joseph form, then symmetrised)
             (the 5-state step: the equal short form (I - K C) P-, upper triangle only,
              which makes it 20 % faster; see ``_step5``)

CRANK_NICOLSON (the default) integrates the stiff electrical equation with the
implicit trapezoidal rule instead, second order in ``h`` like the input::

    a      = Ra(theta)/La,   d = 1 / (1 + a h/2)
    ia-    = d * (ia (1 - a h/2) + h (u - ke*omega)/La)
    F[0,:] = d * [1 - a h/2,  -h ke/La,  -(h/2) (Ra0 alpha/La) (ia + ia-)]

(speed, temperature and load torque keep the Euler step: their time constants
are seconds to an hour). With 5 states ``1/La`` reads ``lam/La`` throughout, and
``F[0, 4] = d * h * ((u - ke*omega) - (Ra/2) ((2 - i) ia + i ia-)) / La`` with
``i`` 1 for Crank-Nicolson and 0 for Euler. Measured on the smooth-ripple plant, 1 kHz interval
means, 10-20 min: Euler 4.8 K and 0.57 % RMS error, Crank-Nicolson 0.7 K and
0.09 % (0.2 K and 0.02 % at 2 kHz).

A step longer than ``gap_s`` is not integrated (see ``prediction.bridge_gap``):
the current is re-seeded from the new sample, speed is kept with a variance that
covers a coast-down, and the temperature goes midway between cooling and
holding the losses, with that spread added to its variance. Samples that no
state the model allows can explain (a frozen, flat-topped, sign-reversed or lost
current channel) are caught from the innovations in windows of ~0.25 s and held
as a prediction, not believed (see :mod:`.plausibility`): on healthy data those
checks change nothing, bit for bit. A sample whose
current is non-finite or at/above ``clip_a`` is not trusted: the filter
predicts through it without a correction. If the state or covariance would
become non-finite, or the state leaves what a motor can do (|ia| < 1e6 A,
|omega| < 1e5 rad/s, -200 K < theta < 2000 K), the step is undone (last good state
kept) and counted.

The kernel also keeps ~1 s running means of ``ia_hat^2`` and ``omega`` in
``carry``: the heating-equivalent operating point for the thermal limits,
independent of how often rows are recorded.

Everything here takes float64 arrays and scalars only; validation lives in the
public wrapper (:mod:`dcmonitor.estimation.estimator`).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
from numba import njit

from dcmonitor.estimation.layout import (
    ALPHA,
    AVG_TAU_S,
    BF,
    CARRY_FROZEN_MAX,
    CARRY_I2_AVG,
    CARRY_INIT,
    CARRY_N,
    CARRY_N_FLAGGED,
    CARRY_N_HELD,
    CARRY_N_NIS,
    CARRY_N_OBS,
    CARRY_N_UNTRUSTED,
    CARRY_N_Y,
    CARRY_NIS_MAX,
    CARRY_STUCK_MAX,
    CARRY_SUM_I2,
    CARRY_SUM_NIS,
    CARRY_SUM_W,
    CARRY_SUM_Y2,
    CARRY_T,
    CARRY_VA,
    CARRY_W_AVG,
    CNT_CLIPPED,
    CNT_EPISODES,
    CNT_FLAGGED,
    CNT_GAPS,
    CNT_HELD,
    CNT_NONFINITE,
    CNT_RESETS,
    CRANK_NICOLSON,
    DCR_N,
    DCR_SI,
    DCR_SV,
    DCR_T0,
    DQ_FLAG,
    DQ_FROZEN,
    DQ_GRACE_T,
    DQ_HOLD,
    DQ_IA_PREV,
    DQ_NIS_N,
    DQ_NIS_SUM,
    DQ_NSNAP,
    DQ_PREV_OK,
    DQ_RANGE_N,
    DQ_RANGE_UNTIL,
    DQ_REASON,
    DQ_RUN_T,
    DQ_STUCK_N,
    DQ_SUM_I,
    DQ_SUM_U,
    DQ_VMAX,
    DQ_VMIN,
    DQ_WIN_END,
    DQ_WIN_N,
    HTH,
    JM,
    K0,
    KE,
    KIR,
    KT,
    KTF,
    LA,
    N_COUNTERS,
    N_MAX,
    OUT_COUNT,
    OUT_FLAGGED,
    OUT_FROZEN_MAX,
    OUT_HELD,
    OUT_IA,
    OUT_IA_RMS,
    OUT_INNOV,
    OUT_INNOV_RMS,
    OUT_LAM,
    OUT_NIS_MAX,
    OUT_NIS_MEAN,
    OUT_OBSERVABLE,
    OUT_OMEGA_MEAN,
    OUT_REASON,
    OUT_STUCK_MAX,
    OUT_T,
    OUT_UNTRUSTED,
    OUT_VAR,
    OUT_VAR_LAM,
    PL_DC_WINDOW_S,
    PL_EMF_VAR,
    PL_FROZEN_V,
    PL_GRACE_S,
    PL_NIS_ON,
    PL_RISE_MAX,
    PL_RISE_MAX_STRICT,
    PL_RISE_MIN,
    PL_RISE_MIN_STRICT,
    PL_STUCK_STEP_A,
    PL_WINDOW_S,
    PL_ZERO_A,
    RA0,
    RANGE_RECALL_S,
    ZC_I1,
    ZC_I2,
    ZC_RUN,
    ZOH,
)
from dcmonitor.estimation.plausibility import evaluate_window
from dcmonitor.estimation.prediction import bridge_gap, hold_step
from dcmonitor.estimation.zero_current import zero_current_reset, zero_current_step

#: The modules whose numba code the kernel compiles in (numba's cache of a function only
#: notices edits of the function's own file: a cached ekf_run would keep an old layout).
_COMPILED_TOGETHER = ("kernel", "layout", "prediction", "plausibility", "zero_current")


def _drop_stale_numba_cache() -> None:
    """Remove the cached machine code of those modules when any of their sources changed."""
    here = Path(__file__).parent
    digest = hashlib.sha256()
    for name in _COMPILED_TOGETHER:
        digest.update((here / f"{name}.py").read_bytes())
    stamp = here / "__pycache__" / "kernel.sources"
    try:
        if stamp.exists() and stamp.read_text() == digest.hexdigest():
            return
        for name in _COMPILED_TOGETHER:
            for f in (here / "__pycache__").glob(f"{name}.*.nb[ic]"):
                f.unlink()
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:  # a read-only install: numba then caches elsewhere, or not at all
        pass


_drop_stale_numba_cache()

#: A current or speed beyond these is not a motor's but a numeric failure: the step is
#: undone like a non-finite one, and P re-seeded.
MAX_CURRENT_A = 1e6
MAX_SPEED_RAD_S = 1e5
#: What a step did: used as it is, used with the temperature projected onto its range, or
#: undone (non-finite, or a variance not positive).
STEP_OK, STEP_PROJECTED, STEP_FAILED = 0, 1, 2
#: Range of the inductance ratio ``lam`` (5 states): a factor 5 either way is not a motor.
MIN_INDUCTANCE_RATIO = 0.2
MAX_INDUCTANCE_RATIO = 5.0


@njit(cache=True, error_model="numpy")
def _coefficients(p):  # type: ignore[no-untyped-def]
    """Loop-invariant coefficients of the 3-state step (divisions done once per batch)."""
    c = np.empty(12)
    c[0] = 1.0 / p[LA]
    c[1] = p[KE] / p[LA]
    c[2] = p[KT] / p[JM]
    c[3] = p[BF] / p[JM]
    c[4] = 1.0 / p[HTH]
    c[5] = p[RA0]
    c[6] = p[RA0] * p[ALPHA]
    c[7] = p[K0]
    c[8] = p[K0] * p[KTF]
    c[9] = p[KIR]
    c[10] = 1.0 / p[JM]
    c[11] = p[KE]
    return c


@njit(cache=True, error_model="numpy", inline="always")
def _predict(x, c, u, h, implicit):  # type: ignore[no-untyped-def]
    """The prediction of current, speed (without TL) and temperature, and their rows of F.

    ``implicit`` is 1.0 for Crank-Nicolson on the current and 0.0 for forward
    Euler: one branch-free formula covers both (a branch costs the compiler's
    vectorisation). Returns ``x0, x1, x2, f00, f01, f02, f10, f11, f20, f21, f22``.
    """
    ia = x[0]
    w = x[1]
    th = x[2]
    inv_la = c[0]
    inv_h = c[4]
    ra = c[5] + c[6] * th
    cool = c[7] + c[8] * abs(w)  # the fan cools in either direction
    # Current: ia- = d (ia (1 - (2 - implicit) a h/2) + h (u - ke w)/La), d = 1/(1 + implicit a h/2)
    half = 0.5 * h * ra * inv_la
    d = 1.0 / (1.0 + implicit * half)
    x0 = (ia * (1.0 - (2.0 - implicit) * half) + h * (u * inv_la - c[1] * w)) * d
    f00 = (1.0 - (2.0 - implicit) * half) * d
    f01 = -h * c[1] * d
    f02 = -0.5 * h * c[6] * inv_la * ((2.0 - implicit) * ia + implicit * x0) * d
    # Speed and temperature: x- = x + h f(x, u), F = I + h A(x)
    x1 = w + h * (c[2] * ia - c[3] * w)
    x2 = th + h * (ia * ia * ra + c[9] * w * w - cool * th) * inv_h
    f10 = h * c[2]
    f11 = 1.0 - h * c[3]
    f20 = 2.0 * h * ia * ra * inv_h
    f21 = -h * (c[8] * th * np.sign(w) - 2.0 * c[9] * w) * inv_h
    f22 = 1.0 + h * (ia * ia * c[6] - cool) * inv_h
    return x0, x1, x2, f00, f01, f02, f10, f11, f20, f21, f22


@njit(cache=True, error_model="numpy", inline="always")
def _project_rise(x2, lo, hi):  # type: ignore[no-untyped-def]
    """The temperature projected onto what the winding can be (``lo..hi`` K), and whether
    it was: a step is never refused for it, and the caller counts the projection for the
    range check."""
    if x2 < lo:
        return lo, STEP_PROJECTED
    if x2 > hi:
        return hi, STEP_PROJECTED
    return x2, STEP_OK


@njit(cache=True, error_model="numpy")
def _step4(x, pm, c, qc, u, h, rd, ik, trusted, implicit, lo, hi):  # type: ignore[no-untyped-def]
    """Predict and correct one EKF step, unrolled on scalars.

    State ``[ia, omega, theta, TL]`` with ``TL`` a random walk: ``F[1, 2] = 0``,
    ``F[1, 3] = -h/J``, ``F``'s last row ``[0, 0, 0, 1]``; the ten distinct
    entries of the symmetric ``P`` are kept in scalars, with the coefficients
    of :func:`_coefficients` and the prediction of :func:`_predict`. The
    3-state filter is this step with ``TL`` and its variance held at exactly
    zero (``qc[3] = 0``): every extra term is then an exact ``+ 0.0``, so the
    results are those of the 3-state algebra, bit for bit.

    Writes ``x`` and ``pm`` only if the result is finite with a positive
    diagonal; returns ``(innovation, innovation^2 / S, ok)``, NaN without a correction.
    """
    x0, x1, x2, f00, f01, f02, f10, f11, f20, f21, f22 = _predict(x, c, u, h, implicit)
    tl = x[3]
    x1 -= h * c[10] * tl
    x3 = tl
    f13 = -h * c[10]
    p00 = pm[0, 0]
    p01 = pm[0, 1]
    p02 = pm[0, 2]
    p03 = pm[0, 3]
    p11 = pm[1, 1]
    p12 = pm[1, 2]
    p13 = pm[1, 3]
    p22 = pm[2, 2]
    p23 = pm[2, 3]
    p33 = pm[3, 3]
    # M = F P (rows 0-2; row 3 of M is row 3 of P)
    m00 = f00 * p00 + f01 * p01 + f02 * p02
    m01 = f00 * p01 + f01 * p11 + f02 * p12
    m02 = f00 * p02 + f01 * p12 + f02 * p22
    m03 = f00 * p03 + f01 * p13 + f02 * p23
    m10 = f10 * p00 + f11 * p01 + f13 * p03
    m11 = f10 * p01 + f11 * p11 + f13 * p13
    m12 = f10 * p02 + f11 * p12 + f13 * p23
    m13 = f10 * p03 + f11 * p13 + f13 * p33
    m20 = f20 * p00 + f21 * p01 + f22 * p02
    m21 = f20 * p01 + f21 * p11 + f22 * p12
    m22 = f20 * p02 + f21 * p12 + f22 * p22
    m23 = f20 * p03 + f21 * p13 + f22 * p23
    # P- = M F^T + Qc h (upper triangle)
    q00 = m00 * f00 + m01 * f01 + m02 * f02 + qc[0] * h
    q01 = m00 * f10 + m01 * f11 + m03 * f13
    q02 = m00 * f20 + m01 * f21 + m02 * f22
    q03 = m03
    q11 = m10 * f10 + m11 * f11 + m13 * f13 + qc[1] * h
    q12 = m10 * f20 + m11 * f21 + m12 * f22
    q13 = m13
    q22 = m20 * f20 + m21 * f21 + m22 * f22 + qc[2] * h
    q23 = m23
    q33 = p33 + qc[3] * h
    innov = math.nan
    nis = math.nan
    if trusted:
        s_inv = 1.0 / (q00 + rd)
        k0 = q00 * s_inv
        k1 = q01 * s_inv
        k2 = q02 * s_inv
        k3 = q03 * s_inv
        innov = ik - x0
        nis = innov * innov * s_inv
        x0 += k0 * innov
        x1 += k1 * innov
        x2 += k2 * innov
        x3 += k3 * innov
        # Joseph form, P = (I - K C) P- (I - K C)^T + K rd K^T, written out:
        # P_ij = q_ij - K_i q_0j - (q_i0 - K_i q_00) K_j + rd K_i K_j.
        t0 = q00 - k0 * q00
        t1 = q01 - k1 * q00
        t2 = q02 - k2 * q00
        t3 = q03 - k3 * q00
        n00 = q00 - k0 * q00 - t0 * k0 + rd * k0 * k0
        n01 = q01 - k0 * q01 - t0 * k1 + rd * k0 * k1
        n02 = q02 - k0 * q02 - t0 * k2 + rd * k0 * k2
        n03 = q03 - k0 * q03 - t0 * k3 + rd * k0 * k3
        n11 = q11 - k1 * q01 - t1 * k1 + rd * k1 * k1
        n12 = q12 - k1 * q02 - t1 * k2 + rd * k1 * k2
        n13 = q13 - k1 * q03 - t1 * k3 + rd * k1 * k3
        n22 = q22 - k2 * q02 - t2 * k2 + rd * k2 * k2
        n23 = q23 - k2 * q03 - t2 * k3 + rd * k2 * k3
        n33 = q33 - k3 * q03 - t3 * k3 + rd * k3 * k3
        q00, q01, q02, q03, q11 = n00, n01, n02, n03, n11
        q12, q13, q22, q23, q33 = n12, n13, n22, n23, n33
    total = x0 + x1 + x2 + x3 + q00 + q01 + q02 + q03 + q11 + q12 + q13 + q22 + q23 + q33
    # Finite with positive variances, else undone and counted (the caller re-seeds P).
    if not (math.isfinite(total) and abs(x0) < MAX_CURRENT_A and abs(x1) < MAX_SPEED_RAD_S
            and q00 > 0.0 and q11 > 0.0 and q22 > 0.0 and q33 >= 0.0):  # fmt: skip
        return math.nan, math.nan, STEP_FAILED
    x2, status = _project_rise(x2, lo, hi)
    x[0] = x0
    x[1] = x1
    x[2] = x2
    x[3] = x3
    pm[0, 0] = q00
    pm[0, 1] = pm[1, 0] = q01
    pm[0, 2] = pm[2, 0] = q02
    pm[0, 3] = pm[3, 0] = q03
    pm[1, 1] = q11
    pm[1, 2] = pm[2, 1] = q12
    pm[1, 3] = pm[3, 1] = q13
    pm[2, 2] = q22
    pm[2, 3] = pm[3, 2] = q23
    pm[3, 3] = q33
    return innov, nis, status


@njit(cache=True, error_model="numpy")
def _step5(x, pm, c, qc, u, h, rd, ik, trusted, implicit, lo, hi):  # type: ignore[no-untyped-def]
    """:func:`_step4` with the inductance ratio ``lam = x[4]`` as a fifth, random-walk state.

    ``F`` has the rows ``[f00 f01 f02 0 f04]``, ``[f10 f11 0 f13 0]``,
    ``[f20 f21 f22 0 0]``, ``e3``, ``e4``; the fifteen distinct entries of ``P``
    are kept in scalars. Same contract as :func:`_step4`.
    """
    ia = x[0]
    w = x[1]
    th = x[2]
    tl = x[3]
    lam = x[4]
    inv_la = c[0] * lam
    ra = c[5] + c[6] * th
    cool = c[7] + c[8] * abs(w)
    half = 0.5 * h * ra * inv_la
    d = 1.0 / (1.0 + implicit * half)
    drive = u - c[11] * w  # u - ke omega
    x0 = (ia * (1.0 - (2.0 - implicit) * half) + h * inv_la * drive) * d
    f00 = (1.0 - (2.0 - implicit) * half) * d
    f01 = -h * c[1] * lam * d
    mix = (2.0 - implicit) * ia + implicit * x0
    f02 = -0.5 * h * c[6] * inv_la * mix * d
    f04 = h * c[0] * (drive - 0.5 * ra * mix) * d
    x1 = w + h * (c[2] * ia - c[3] * w - c[10] * tl)
    x2 = th + h * (ia * ia * ra + c[9] * w * w - cool * th) * c[4]
    f10 = h * c[2]
    f11 = 1.0 - h * c[3]
    f13 = -h * c[10]
    f20 = 2.0 * h * ia * ra * c[4]
    f21 = -h * (c[8] * th * np.sign(w) - 2.0 * c[9] * w) * c[4]
    f22 = 1.0 + h * (ia * ia * c[6] - cool) * c[4]
    x3 = tl
    x4 = lam
    p00 = pm[0, 0]
    p01 = pm[0, 1]
    p02 = pm[0, 2]
    p03 = pm[0, 3]
    p04 = pm[0, 4]
    p11 = pm[1, 1]
    p12 = pm[1, 2]
    p13 = pm[1, 3]
    p14 = pm[1, 4]
    p22 = pm[2, 2]
    p23 = pm[2, 3]
    p24 = pm[2, 4]
    p33 = pm[3, 3]
    p34 = pm[3, 4]
    p44 = pm[4, 4]
    # M = F P (rows 0-2; rows 3 and 4 of M are those of P)
    m00 = f00 * p00 + f01 * p01 + f02 * p02 + f04 * p04
    m01 = f00 * p01 + f01 * p11 + f02 * p12 + f04 * p14
    m02 = f00 * p02 + f01 * p12 + f02 * p22 + f04 * p24
    m03 = f00 * p03 + f01 * p13 + f02 * p23 + f04 * p34
    m04 = f00 * p04 + f01 * p14 + f02 * p24 + f04 * p44
    m10 = f10 * p00 + f11 * p01 + f13 * p03
    m11 = f10 * p01 + f11 * p11 + f13 * p13
    m12 = f10 * p02 + f11 * p12 + f13 * p23
    m13 = f10 * p03 + f11 * p13 + f13 * p33
    m14 = f10 * p04 + f11 * p14 + f13 * p34
    m20 = f20 * p00 + f21 * p01 + f22 * p02
    m21 = f20 * p01 + f21 * p11 + f22 * p12
    m22 = f20 * p02 + f21 * p12 + f22 * p22
    m23 = f20 * p03 + f21 * p13 + f22 * p23
    m24 = f20 * p04 + f21 * p14 + f22 * p24
    # P- = M F^T + Qc h (upper triangle)
    q00 = m00 * f00 + m01 * f01 + m02 * f02 + m04 * f04 + qc[0] * h
    q01 = m00 * f10 + m01 * f11 + m03 * f13
    q02 = m00 * f20 + m01 * f21 + m02 * f22
    q03 = m03
    q04 = m04
    q11 = m10 * f10 + m11 * f11 + m13 * f13 + qc[1] * h
    q12 = m10 * f20 + m11 * f21 + m12 * f22
    q13 = m13
    q14 = m14
    q22 = m20 * f20 + m21 * f21 + m22 * f22 + qc[2] * h
    q23 = m23
    q24 = m24
    q33 = p33 + qc[3] * h
    q34 = p34
    q44 = p44 + qc[4] * h
    innov = math.nan
    nis = math.nan
    if trusted:
        s_inv = 1.0 / (q00 + rd)
        k0 = q00 * s_inv
        k1 = q01 * s_inv
        k2 = q02 * s_inv
        k3 = q03 * s_inv
        k4 = q04 * s_inv
        innov = ik - x0
        nis = innov * innov * s_inv
        x0 += k0 * innov
        x1 += k1 * innov
        x2 += k2 * innov
        x3 += k3 * innov
        x4 += k4 * innov
        # Joseph form, as in _step4 (the short form (I - K C) P- equals it only in exact
        # arithmetic; with the resistance and inductance unobservable for hours, as on a
        # chopper, its round-off lost positivity and refused nearly every step).
        t0 = q00 - k0 * q00
        t1 = q01 - k1 * q00
        t2 = q02 - k2 * q00
        t3 = q03 - k3 * q00
        t4 = q04 - k4 * q00
        n00 = q00 - k0 * q00 - t0 * k0 + rd * k0 * k0
        n01 = q01 - k0 * q01 - t0 * k1 + rd * k0 * k1
        n02 = q02 - k0 * q02 - t0 * k2 + rd * k0 * k2
        n03 = q03 - k0 * q03 - t0 * k3 + rd * k0 * k3
        n04 = q04 - k0 * q04 - t0 * k4 + rd * k0 * k4
        n11 = q11 - k1 * q01 - t1 * k1 + rd * k1 * k1
        n12 = q12 - k1 * q02 - t1 * k2 + rd * k1 * k2
        n13 = q13 - k1 * q03 - t1 * k3 + rd * k1 * k3
        n14 = q14 - k1 * q04 - t1 * k4 + rd * k1 * k4
        n22 = q22 - k2 * q02 - t2 * k2 + rd * k2 * k2
        n23 = q23 - k2 * q03 - t2 * k3 + rd * k2 * k3
        n24 = q24 - k2 * q04 - t2 * k4 + rd * k2 * k4
        n33 = q33 - k3 * q03 - t3 * k3 + rd * k3 * k3
        n34 = q34 - k3 * q04 - t3 * k4 + rd * k3 * k4
        n44 = q44 - k4 * q04 - t4 * k4 + rd * k4 * k4
        q00, q01, q02, q03, q04 = n00, n01, n02, n03, n04
        q11, q12, q13, q14, q22 = n11, n12, n13, n14, n22
        q23, q24, q33, q34, q44 = n23, n24, n33, n34, n44
    total = (x0 + x1 + x2 + x3 + x4 + q00 + q01 + q02 + q03 + q04 + q11 + q12 + q13 + q14
             + q22 + q23 + q24 + q33 + q34 + q44)  # fmt: skip
    if not (math.isfinite(total) and abs(x0) < MAX_CURRENT_A and abs(x1) < MAX_SPEED_RAD_S
            and q00 > 0.0 and q11 > 0.0 and q22 > 0.0 and q33 > 0.0
            and q44 > 0.0):  # fmt: skip
        return math.nan, math.nan, STEP_FAILED
    x2, status = _project_rise(x2, lo, hi)
    # The inductance ratio too; a motor's La is not off by a factor of five. Where it is
    # unobservable (no ripple) its random walk stays, and its variance says so.
    x4 = min(max(x4, MIN_INDUCTANCE_RATIO), MAX_INDUCTANCE_RATIO)
    x[0] = x0
    x[1] = x1
    x[2] = x2
    x[3] = x3
    x[4] = x4
    pm[0, 0] = q00
    pm[0, 1] = pm[1, 0] = q01
    pm[0, 2] = pm[2, 0] = q02
    pm[0, 3] = pm[3, 0] = q03
    pm[0, 4] = pm[4, 0] = q04
    pm[1, 1] = q11
    pm[1, 2] = pm[2, 1] = q12
    pm[1, 3] = pm[3, 1] = q13
    pm[1, 4] = pm[4, 1] = q14
    pm[2, 2] = q22
    pm[2, 3] = pm[3, 2] = q23
    pm[2, 4] = pm[4, 2] = q24
    pm[3, 3] = q33
    pm[3, 4] = pm[4, 3] = q34
    pm[4, 4] = q44
    return innov, nis, status


@njit(cache=True, error_model="numpy", inline="always")
def _zc_load(carry):  # type: ignore[no-untyped-def]
    """The zero-current readings' per-sample state from the carry, for registers:
    ``(run, i1, i2, span sum of va, of ia, count, span open)``."""
    return (carry[ZC_RUN], carry[ZC_I1], carry[ZC_I2], carry[DCR_SV], carry[DCR_SI],
            carry[DCR_N], carry[DCR_T0] > 0.0)  # fmt: skip


@njit(cache=True, error_model="numpy", inline="always")
def _zc_store(carry, run, i1, i2, sv, si, cnt):  # type: ignore[no-untyped-def]
    """Back into the carry: what :func:`_zc_load` took out."""
    carry[ZC_RUN] = run
    carry[ZC_I1] = i1
    carry[ZC_I2] = i2
    carry[DCR_SV] = sv
    carry[DCR_SI] = si
    carry[DCR_N] = cnt


@njit(cache=True, error_model="numpy")
def _reseed_covariance(pm, n, p0):  # type: ignore[no-untyped-def]
    """``P = diag(p0)`` over the ``n`` states in use (the others stay exactly zero)."""
    for i in range(pm.shape[0]):
        for j in range(pm.shape[1]):
            pm[i, j] = 0.0
        if i < n:
            pm[i, i] = p0[i]


@njit(cache=True, error_model="numpy", nogil=True)
def ekf_run(  # type: ignore[no-untyped-def]
    t, va, ia, x, pm, carry, p, qc, rc, p0, mode, gap_s, clip_a, obs_a, rec_idx, out, pl
):
    """Run the EKF over one batch, in place on ``x``, ``pm`` and ``carry``.

    Parameters
    ----------
    t, va, ia : (N,) float64, time (s, strictly increasing), voltage (V), current (A).
    x : (n,) float64 state (n = 3, 4 or 5), updated in place. pm : (n, n) covariance, in place.
    carry : (N_CARRY,) float64 ``[t_last (s), va_last (V), initialised (0/1), sums...]``
        and the data-quality state (``layout.DQ_*``).
    p : (11,) float64 parameter vector. qc : (n,) process-noise densities
        (A^2/s, (rad/s)^2/s, K^2/s, (N*m)^2/s, 1/s). rc : current-noise density, A^2*s.
    p0 : (n,) initial variances used when a state is (re)seeded.
    mode : ZOH, TRAPEZOID or CRANK_NICOLSON. gap_s : longest step integrated, s.
    clip_a : currents with ``|ia| >= clip_a`` are not trusted, A (inf: off).
    obs_a : ``|ia_hat|`` from which the state counts as observable, A.
    rec_idx : (M,) int64, sorted sample indices at which a row of ``out`` is written.
    out : (M, N_OUT) float64, written in place.
    pl : (N_PL,) float64 data-quality settings (``layout.PL_*``).

    Returns
    -------
    (N_COUNTERS,) int64 counters: clipped, non-finite, numeric resets, gaps, samples
    held and flagged as implausible, flagged episodes begun.
    """
    n = x.shape[0]
    # Work on N_MAX states; with 3, TL and its variance stay exactly zero (see _step4),
    # and below 5 the inductance ratio is not used.
    x_out = x
    pm_out = pm
    x = np.zeros(N_MAX)
    pm = np.zeros((N_MAX, N_MAX))
    x[:n] = x_out
    pm[:n, :n] = pm_out
    qc5 = np.zeros(N_MAX)
    qc5[:n] = qc
    qc = qc5
    p05 = np.zeros(N_MAX)
    p05[:n] = p0
    p0 = p05
    counters = np.zeros(N_COUNTERS, dtype=np.int64)
    cf = _coefficients(p)
    implicit = 1.0 if mode == CRANK_NICOLSON else 0.0
    h_last = math.nan
    rd = math.nan
    ew = math.nan
    nis_cap = math.inf
    tau_e = p[LA] / p[RA0]  # electrical time constant at ambient, s
    i2_avg = carry[CARRY_I2_AVG]
    w_avg = carry[CARRY_W_AVG]
    # The zero-current readings' per-sample state, in registers (zero_current.py keeps it
    # in the carry; written back before it runs, and at the end).
    zc_run, zc_i1, zc_i2, dc_sv, dc_si, dc_n, dc_open = _zc_load(carry)
    r = 0
    n_rec = rec_idx.shape[0]
    s_i2 = carry[CARRY_SUM_I2]
    s_w = carry[CARRY_SUM_W]
    s_y2 = carry[CARRY_SUM_Y2]
    n_y = int(carry[CARRY_N_Y])
    n_obs = int(carry[CARRY_N_OBS])
    n_cnt = int(carry[CARRY_N])
    n_untrusted = int(carry[CARRY_N_UNTRUSTED])
    t_last = carry[CARRY_T]
    va_last = carry[CARRY_VA]
    initialised = carry[CARRY_INIT] != 0.0
    # Data quality (see plausibility.py): the window's statistics, and the run of
    # bit-identical current samples.
    win_s = pl[PL_WINDOW_S]
    stuck_a = pl[PL_STUCK_STEP_A]
    frozen_v = pl[PL_FROZEN_V]
    held = carry[DQ_HOLD] != 0.0
    flagged = carry[DQ_FLAG] != 0.0
    win_end = carry[DQ_WIN_END]
    win_start = win_end - win_s
    win_n = int(carry[DQ_WIN_N])
    nis_sum = carry[DQ_NIS_SUM]
    nis_n = int(carry[DQ_NIS_N])
    stuck_n = int(carry[DQ_STUCK_N])
    frozen_s = carry[DQ_FROZEN]
    run_t = carry[DQ_RUN_T]
    vmin = carry[DQ_VMIN]
    vmax = carry[DQ_VMAX]
    ia_prev = carry[DQ_IA_PREV]
    prev_ok = carry[DQ_PREV_OK] != 0.0
    sum_u = carry[DQ_SUM_U]
    sum_i = carry[DQ_SUM_I]
    n_flagged = int(carry[CARRY_N_FLAGGED])
    rise_lo = pl[PL_RISE_MIN]
    rise_hi = pl[PL_RISE_MAX]
    strict_lo = pl[PL_RISE_MIN_STRICT]
    strict_hi = pl[PL_RISE_MAX_STRICT]
    range_n = int(carry[DQ_RANGE_N])
    zero_a = pl[PL_ZERO_A]
    emf_var = pl[PL_EMF_VAR]
    dc_win = pl[PL_DC_WINDOW_S]
    s_nis = carry[CARRY_SUM_NIS]
    n_nis = int(carry[CARRY_N_NIS])
    n_held = int(carry[CARRY_N_HELD])
    tot_held = 0
    tot_flagged = 0
    for k in range(t.shape[0]):
        tk = t[k]
        vk = va[k]
        ik = ia[k]
        if not math.isfinite(vk):
            counters[CNT_NONFINITE] += 1
            vk = va_last
        trusted = math.isfinite(ik) and abs(ik) < clip_a
        if not math.isfinite(ik):
            counters[CNT_NONFINITE] += 1
        elif not trusted:
            counters[CNT_CLIPPED] += 1
        innov = math.nan  # the filter's innovation (NaN: no correction)
        ci = math.nan  # the one the checks see: the filter's, or the check filter's if held
        nis = math.nan
        steady = True  # a step integrated (a run of identical samples may go on)
        if not initialised:
            # First sample ever: the current is measured, so take it as the state.
            if trusted:
                x[0] = ik
            initialised = True
            i2_avg = x[0] * x[0]
            w_avg = x[1]
            carry[DQ_GRACE_T] = tk + pl[PL_GRACE_S]
            win_end = tk + win_s
            win_start = tk
            steady = False
        else:
            h = tk - t_last
            if h != h_last:
                rd = rc / h
                ew = h / (AVG_TAU_S + h)
                # A window whose NIS sum passes this can only end above the threshold:
                # it is judged at once (a gross fault is held within milliseconds).
                nis_cap = pl[PL_NIS_ON] * win_s / h
                h_last = h
            if h > gap_s:
                counters[CNT_GAPS] += 1
                steady = False
                if held:
                    hold_step(x, pm, n, p, cf, qc, p0, carry, 0.0, h, rd, ik, trusted,
                              implicit, True)  # fmt: skip
                else:
                    if not bridge_gap(x, pm, n, p, p0, qc, h, ik if trusted else x[0]):
                        counters[CNT_RESETS] += 1
                    carry[DQ_GRACE_T] = tk + pl[PL_GRACE_S]
                    carry[DQ_NSNAP] = 0.0  # a good state from before a gap is not kept
                _zc_store(carry, zc_run, zc_i1, zc_i2, dc_sv, dc_si, dc_n)
                zero_current_reset(carry)  # no reading across a gap
                zc_run, zc_i1, zc_i2, dc_sv, dc_si, dc_n, dc_open = _zc_load(carry)
            else:
                u = va_last if mode == ZOH else 0.5 * (va_last + vk)
                if h > tau_e:
                    # Longer than the electrical time constant: the current's course within
                    # the step is not resolved, so its innovations cannot judge the samples.
                    carry[DQ_GRACE_T] = tk + pl[PL_GRACE_S]
                if held:
                    ci, nis = hold_step(x, pm, n, p, cf, qc, p0, carry, u, h, rd, ik, trusted,
                                        implicit, False)  # fmt: skip
                    _zc_store(carry, zc_run, zc_i1, zc_i2, dc_sv, dc_si, dc_n)
                    zero_current_reset(carry)  # nor across held samples
                    zc_run, zc_i1, zc_i2, dc_sv, dc_si, dc_n, dc_open = _zc_load(carry)
                    if trusted:
                        sum_u += u
                        sum_i += ik
                else:
                    if n == 5:
                        innov, nis, st = _step5(x, pm, cf, qc, u, h, rd, ik, trusted, implicit,
                                                rise_lo, rise_hi)  # fmt: skip
                    else:
                        innov, nis, st = _step4(x, pm, cf, qc, u, h, rd, ik, trusted, implicit,
                                                rise_lo, rise_hi)  # fmt: skip
                    if st == STEP_FAILED:
                        # Undone: the state stays, and P starts again from its initial
                        # variances, so the next step is not the same failing one (a filter
                        # that refused its steps froze at the last good state).
                        counters[CNT_RESETS] += 1
                        _reseed_covariance(pm, n, p0)
                    elif st == STEP_PROJECTED or (
                        carry[DQ_RANGE_UNTIL] != 0.0  # 0: none yet
                        and tk < carry[DQ_RANGE_UNTIL] + RANGE_RECALL_S
                        and not strict_lo <= x[2] <= strict_hi
                    ):
                        # Projected, or, within an hour of samples that were, beyond the
                        # range before the Ra0 uncertainty widened it: the same samples
                        # again, not a motor whose Ra0 is off its datasheet.
                        range_n += 1
                    if zero_a > 0.0:  # intervals without current (zero_current.py)
                        if zc_run > 0.0 or (trusted and abs(ik) < zero_a):
                            _zc_store(carry, zc_run, zc_i1, zc_i2, dc_sv, dc_si, dc_n)
                            zero_current_step(x, pm, n, p, carry, t_last, va_last, vk, ik,
                                              trusted, zero_a, emf_var, dc_win, rise_lo,
                                              rise_hi)  # fmt: skip
                            zc_run, zc_i1, zc_i2, dc_sv, dc_si, dc_n, dc_open = _zc_load(carry)
                        else:  # current flows: the run of none stays 0 (zero_current_step)
                            zc_i2 = zc_i1
                            zc_i1 = ik
                            if dc_open:
                                dc_sv += vk
                                dc_si += ik if trusted else x[0]
                                dc_n += 1.0
                    ci = innov
        t_last = tk
        va_last = vk
        # Heating-equivalent operating point: ~1 s running means, whatever is recorded
        # (held at the last good one while the samples are held).
        if ew == ew and not held:
            i2_avg += ew * (x[0] * x[0] - i2_avg)
            w_avg += ew * (x[1] - w_avg)
        # Data-quality statistics: innovations, and repeated current samples.
        win_n += 1
        if nis == nis:
            nis_sum += nis
            nis_n += 1
        if trusted and prev_ok and steady and ik == ia_prev:
            vmin = min(vmin, vk)
            vmax = max(vmax, vk)
            if abs(ci) > stuck_a:
                stuck_n += 1  # repeated where the model expected the current to move on
            if vmax - vmin > frozen_v:
                frozen_s = max(frozen_s, tk - run_t)
        else:
            run_t = tk
            vmin = vk
            vmax = vk
        prev_ok = trusted
        if trusted:
            ia_prev = ik
        if tk >= win_end or (nis_sum > nis_cap and not held):
            carry[CARRY_I2_AVG] = i2_avg
            carry[CARRY_W_AVG] = w_avg
            held = evaluate_window(
                x, pm, n, p, p0, qc, carry, pl, obs_a, tk, ik, trusted, held,
                nis_sum, nis_n, stuck_n, win_n, frozen_s, sum_u, sum_i, tk - win_start,
                range_n,
            )  # fmt: skip
            i2_avg = carry[CARRY_I2_AVG]
            w_avg = carry[CARRY_W_AVG]
            now_flagged = carry[DQ_FLAG] != 0.0
            if now_flagged and not flagged:
                counters[CNT_EPISODES] += 1
            flagged = now_flagged
            win_end = tk + win_s
            win_start = tk
            win_n = 0
            nis_sum = 0.0
            nis_n = 0
            stuck_n = 0
            frozen_s = 0.0
            sum_u = 0.0
            sum_i = 0.0
            range_n = 0
        # Interval statistics for the next recorded row.
        n_cnt += 1
        s_i2 += i2_avg if held else x[0] * x[0]
        s_w += x[1]
        n_held += held
        n_flagged += flagged
        tot_held += held
        tot_flagged += flagged
        if not math.isnan(innov) and abs(x[0]) >= obs_a:
            n_obs += 1  # corrected by a sample with current: observed, not predicted
        if math.isnan(innov):
            n_untrusted += 1
        else:
            s_y2 += innov * innov
            n_y += 1
            s_nis += nis
            n_nis += 1
        if r < n_rec and rec_idx[r] == k:
            row = out[r]
            row[OUT_T] = tk
            for i in range(4):
                row[OUT_IA + i] = x[i] if i < n else 0.0
                row[OUT_VAR + i] = pm[i, i] if i < n else 0.0
            row[OUT_INNOV] = innov
            row[OUT_INNOV_RMS] = math.sqrt(s_y2 / n_y) if n_y > 0 else math.nan
            row[OUT_IA_RMS] = math.sqrt(s_i2 / n_cnt)
            row[OUT_OMEGA_MEAN] = s_w / n_cnt
            row[OUT_OBSERVABLE] = n_obs / n_cnt
            row[OUT_COUNT] = n_cnt
            row[OUT_UNTRUSTED] = n_untrusted
            row[OUT_LAM] = x[4] if n == 5 else 1.0
            row[OUT_VAR_LAM] = pm[4, 4] if n == 5 else 0.0
            row[OUT_FLAGGED] = n_flagged / n_cnt
            row[OUT_HELD] = n_held / n_cnt
            row[OUT_NIS_MAX] = carry[CARRY_NIS_MAX]
            row[OUT_STUCK_MAX] = carry[CARRY_STUCK_MAX]
            row[OUT_FROZEN_MAX] = carry[CARRY_FROZEN_MAX]
            row[OUT_REASON] = carry[DQ_REASON] if flagged else 0.0
            row[OUT_NIS_MEAN] = s_nis / n_nis if n_nis > 0 else math.nan
            s_nis = 0.0
            n_nis = 0
            carry[CARRY_NIS_MAX] = 0.0
            carry[CARRY_STUCK_MAX] = 0.0
            carry[CARRY_FROZEN_MAX] = 0.0
            r += 1
            s_i2 = 0.0
            s_w = 0.0
            s_y2 = 0.0
            n_y = 0
            n_obs = 0
            n_cnt = 0
            n_untrusted = 0
            n_flagged = 0
            n_held = 0
    counters[CNT_HELD] = tot_held
    counters[CNT_FLAGGED] = tot_flagged
    x_out[:] = x[:n]
    pm_out[:, :] = pm[:n, :n]
    carry[CARRY_T] = t_last
    carry[CARRY_VA] = va_last
    carry[CARRY_INIT] = 1.0 if initialised else 0.0
    carry[CARRY_SUM_I2] = s_i2
    carry[CARRY_SUM_W] = s_w
    carry[CARRY_SUM_Y2] = s_y2
    carry[CARRY_N_Y] = n_y
    carry[CARRY_N_OBS] = n_obs
    carry[CARRY_N] = n_cnt
    carry[CARRY_N_UNTRUSTED] = n_untrusted
    carry[CARRY_I2_AVG] = i2_avg
    carry[CARRY_W_AVG] = w_avg
    _zc_store(carry, zc_run, zc_i1, zc_i2, dc_sv, dc_si, dc_n)
    carry[CARRY_N_FLAGGED] = n_flagged
    carry[CARRY_N_HELD] = n_held
    carry[DQ_WIN_END] = win_end
    carry[DQ_WIN_N] = win_n
    carry[DQ_NIS_SUM] = nis_sum
    carry[DQ_NIS_N] = nis_n
    carry[DQ_STUCK_N] = stuck_n
    carry[DQ_FROZEN] = frozen_s
    carry[DQ_RUN_T] = run_t
    carry[DQ_VMIN] = vmin
    carry[DQ_VMAX] = vmax
    carry[DQ_IA_PREV] = ia_prev
    carry[DQ_PREV_OK] = 1.0 if prev_ok else 0.0
    carry[DQ_SUM_U] = sum_u
    carry[DQ_SUM_I] = sum_i
    carry[DQ_RANGE_N] = range_n
    carry[CARRY_SUM_NIS] = s_nis
    carry[CARRY_N_NIS] = n_nis
    return counters
