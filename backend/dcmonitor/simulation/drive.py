"""The thyristor-fed DC drive plant (model.md §2, §9), integrated in numba.

Armature circuit with the converter (single-phase fully-controlled bridge,
50 Hz, discontinuous conduction, optional smoothing choke ``Lch`` outside the
motor), mechanics with a load torque ``TL = c*omega + T0`` (T0 reactive: it
never drives the shaft backwards), a two-node thermal truth with a scheduled
ventilation fault and a drifting ambient (:func:`thermal_network_step`), and a cascaded
speed/current controller acting on the true speed::

    conducting (pair sign s):  (La + Lch) di/dt = s*Vm*sin(w t) - Ra(theta_w)*i - ke*omega
                               va (motor terminals) = s*Vm*sin(w t) - Lch*di/dt
    blocked:                   i = 0,  va = ke*omega
    J domega/dt = kt*i - b_m*omega - TL

A pair fired at angle ``alpha`` of its half-cycle turns on when its voltage
exceeds the EMF (long firing pulse), commutates the other pair at once (no
source inductance) and stops when the current reaches zero. Electrical and
mechanical states use RK4 on a fixed substep, split exactly at firing
instants and at current zeros; the thermal network steps once per sample.

Units: s, A, V, rad/s, K (rises above ambient), W, J.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Plant vector layout. The PWM chopper's entries (chopper.py) follow the bridge's: DC link
# voltage (V), carrier frequency (Hz), dead time (s), carrier phase at t = 0 (fraction of a
# period) and the converter kind (0: thyristor bridge, 1: chopper).
(RA0, LA, KE, KT, ALPHA, JM, BM, LCH, VM, WM, AMIN, AMAX, KPW, KIW, ILIM, KPI, KII, RAMP,
 HW, HC, GWC, K0C, KTF, KIR, SINGLE, FAULT_T, FAULT_K0, FAULT_FAN, AMB_RATE, AMB_SWING,
 AMB_PERIOD, VDC, FPWM, TDEAD, PHASE, CONV_KIND) = range(36)  # fmt: skip
N_PLANT = 36

# Schedule columns: from time (s): speed reference (rad/s), viscous load c (N*m*s/rad),
# constant load T0 (N*m), enabled (0/1), open-loop firing angle (deg; NaN: closed loop),
# open-loop modulation index of the chopper (-1..1; NaN: closed loop; the bridge ignores it).
S_T, S_WREF, S_VISC, S_CONST, S_ON, S_ALPHA, S_DUTY = range(7)
N_SCHED = 7

# Truth row columns.
(TR_T, TR_OMEGA, TR_THETA_W, TR_THETA_C, TR_IA_MEAN, TR_IA_RMS, TR_TL, TR_VA_MEAN,
 TR_ALPHA, TR_CONDUCTING, TR_AMBIENT) = range(11)  # fmt: skip
N_TRUTH = 11

# Energy accumulators, J: from the source (bridge), copper loss, converted (EMF * i),
# motor friction, delivered to the load.
E_SOURCE, E_COPPER, E_EMF, E_FRICTION, E_LOAD = range(5)
N_ENERGY = 5

# Integrator state carried between samples.
(C_I, C_W, C_THW, C_THC, C_COND, C_SIGN, C_WREF, C_IW, C_II, C_HC_INT, C_HC_N,
 C_HC_IDX, C_TFIRE, C_FSIGN, C_ALPHA, C_ARMED) = range(16)  # fmt: skip
N_CARRY = 16


@njit(cache=True, error_model="numpy")
def ambient_offset_k(pv, t):  # type: ignore[no-untyped-def]
    """Ambient at true time ``t`` (s) above the plant's reference ambient, K."""
    return pv[AMB_RATE] * t + pv[AMB_SWING] * math.sin(2.0 * math.pi * t / pv[AMB_PERIOD])


@njit(cache=True, error_model="numpy")
def thermal_network_step(c, pv, p_cu, w, t, h):  # type: ignore[no-untyped-def]
    """Advance the thermal truth over ``[t, t + h]`` (s) at copper loss ``p_cu`` (W), speed ``w``.

    Two nodes (rises above the reference ambient, K): the winding ``HW`` takes the
    copper loss and passes heat through ``GWC`` to the core/frame ``HC``, which takes
    the iron loss ``KIR w^2`` and gives heat to the ambient (``ambient_offset_k``)
    through ``K0C (1 + KTF |w|)``; from ``FAULT_T`` on a ventilation fault scales
    ``K0C`` by ``FAULT_K0`` and the fan effect ``KTF`` by ``FAULT_FAN``. ``SINGLE``: one node,
    the estimator's own model (the winding is the core). Forward Euler at the sample
    rate: the fastest thermal time constant is tens of seconds.
    """
    k0 = pv[K0C]
    kt = pv[KTF]
    if t >= pv[FAULT_T]:
        k0 *= pv[FAULT_K0]
        kt *= pv[FAULT_FAN]
    out = k0 * (1.0 + kt * abs(w))
    amb = ambient_offset_k(pv, t)
    p_fe = pv[KIR] * w * w
    thw = c[C_THW]
    thc = c[C_THC]
    if pv[SINGLE] != 0.0:
        c[C_THW] = thw + h * (p_cu + p_fe - out * (thw - amb)) / pv[HW]
        c[C_THC] = c[C_THW]
    else:
        q = pv[GWC] * (thw - thc)
        c[C_THW] = thw + h * (p_cu - q) / pv[HW]
        c[C_THC] = thc + h * (p_fe + q - out * (thc - amb)) / pv[HC]


@njit(cache=True, error_model="numpy")
def _derivs(t, i, w, s, cond, pv, ra, visc, t0):  # type: ignore[no-untyped-def]
    """(di/dt, domega/dt) in the present conduction mode."""
    if cond:
        di = (s * pv[VM] * math.sin(pv[WM] * t) - ra * i - pv[KE] * w) / (pv[LA] + pv[LCH])
    else:
        di = 0.0
    drive = pv[KT] * i - (pv[BM] + visc) * w
    if w > 1e-9:
        dw = (drive - t0) / pv[JM]
    else:  # at rest a reactive load only holds the shaft
        dw = max(drive - t0, 0.0) / pv[JM]
    return di, dw


@njit(cache=True, error_model="numpy")
def _rk4(t, i, w, h, s, cond, pv, ra, visc, t0):  # type: ignore[no-untyped-def]
    a1, b1 = _derivs(t, i, w, s, cond, pv, ra, visc, t0)
    a2, b2 = _derivs(t + 0.5 * h, i + 0.5 * h * a1, w + 0.5 * h * b1, s, cond, pv, ra, visc, t0)
    a3, b3 = _derivs(t + 0.5 * h, i + 0.5 * h * a2, w + 0.5 * h * b2, s, cond, pv, ra, visc, t0)
    a4, b4 = _derivs(t + h, i + h * a3, w + h * b3, s, cond, pv, ra, visc, t0)
    i1 = i + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    w1 = max(w + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4), 0.0)
    return i1, w1


@njit(cache=True, error_model="numpy")
def _hermite(y0, y1, d0, d1, h, tau):  # type: ignore[no-untyped-def]
    """Cubic Hermite interpolant at fraction ``tau`` of a step of length ``h``."""
    t2 = tau * tau
    t3 = t2 * tau
    return (
        (2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + tau) * h * d0
        + (-2 * t3 + 3 * t2) * y1 + (t3 - t2) * h * d1
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def _piece(t, h, c, pv, ra, visc, t0, acc, en):  # type: ignore[no-untyped-def]
    """Integrate one piece [t, t+h] without events inside; accumulate interval sums.

    ``acc``: [int ia dt, int ia^2 dt, int va dt] over the present sample;
    ``en``: energy accumulators. Returns the length actually integrated (shorter
    if the current reached zero, after which the bridge blocks).
    """
    i0 = c[C_I]
    w0 = c[C_W]
    cond = c[C_COND] != 0.0
    s = c[C_SIGN]
    i1, w1 = _rk4(t, i0, w0, h, s, cond, pv, ra, visc, t0)
    if cond and i1 < 0.0:
        # Current zero inside the piece: locate it on the Hermite interpolant, redo to it.
        d0, _ = _derivs(t, i0, w0, s, cond, pv, ra, visc, t0)
        d1, _ = _derivs(t + h, i1, w1, s, cond, pv, ra, visc, t0)
        lo = 0.0
        hi = 1.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if _hermite(i0, i1, d0, d1, h, mid) > 0.0:
                lo = mid
            else:
                hi = mid
        h = hi * h
        i1, w1 = _rk4(t, i0, w0, h, s, cond, pv, ra, visc, t0)
        i1 = 0.0
    di0, dw0 = _derivs(t, i0, w0, s, cond, pv, ra, visc, t0)
    di1, dw1 = _derivs(t + h, i1, w1, s, cond, pv, ra, visc, t0)
    # Simpson with the Hermite midpoint: fifth-order sums over the piece.
    im = 0.5 * (i0 + i1) + h * (di0 - di1) / 8.0
    wm = 0.5 * (w0 + w1) + h * (dw0 - dw1) / 8.0
    acc[0] += 0.5 * h * (i0 + i1) + h * h * (di0 - di1) / 12.0
    acc[1] += h / 6.0 * (i0 * i0 + 4.0 * im * im + i1 * i1)
    ke = pv[KE]
    if cond:
        wmn = pv[WM]
        vs0 = s * pv[VM] * math.sin(wmn * t)
        vsm = s * pv[VM] * math.sin(wmn * (t + 0.5 * h))
        vs1 = s * pv[VM] * math.sin(wmn * (t + h))
        acc[2] += s * pv[VM] / wmn * (math.cos(wmn * t) - math.cos(wmn * (t + h)))
        acc[2] -= pv[LCH] * (i1 - i0)
        en[E_SOURCE] += h / 6.0 * (vs0 * i0 + 4.0 * vsm * im + vs1 * i1)
    else:
        acc[2] += ke * (0.5 * h * (w0 + w1) + h * h * (dw0 - dw1) / 12.0)
    en[E_COPPER] += ra * h / 6.0 * (i0 * i0 + 4.0 * im * im + i1 * i1)
    en[E_EMF] += ke * h / 6.0 * (w0 * i0 + 4.0 * wm * im + w1 * i1)
    en[E_FRICTION] += pv[BM] * h / 6.0 * (w0 * w0 + 4.0 * wm * wm + w1 * w1)
    tl0 = visc * w0 + (t0 if w0 > 1e-9 else 0.0)
    tlm = visc * wm + (t0 if wm > 1e-9 else 0.0)
    tl1 = visc * w1 + (t0 if w1 > 1e-9 else 0.0)
    en[E_LOAD] += h / 6.0 * (tl0 * w0 + 4.0 * tlm * wm + tl1 * w1)
    c[C_I] = i1
    c[C_W] = w1
    if cond and i1 == 0.0:
        c[C_COND] = 0.0
    return h


@njit(cache=True, error_model="numpy")
def _control(c, pv, seg, ra):  # type: ignore[no-untyped-def]
    """Firing angle for the half-cycle starting now, rad (NaN: do not fire)."""
    dt = math.pi / pv[WM]
    i_meas = c[C_HC_INT] / dt
    if seg[S_ON] == 0.0:
        c[C_IW] = 0.0
        c[C_II] = 0.0
        c[C_WREF] = c[C_W]
        return math.nan
    if not math.isnan(seg[S_ALPHA]):  # open loop, within the converter's range
        return min(max(seg[S_ALPHA] * math.pi / 180.0, pv[AMIN]), pv[AMAX])
    # Speed reference ramps towards the segment's target.
    target = seg[S_WREF]
    step = pv[RAMP] * dt
    c[C_WREF] += min(max(target - c[C_WREF], -step), step)
    e_w = c[C_WREF] - c[C_W]
    i_ref = pv[KPW] * e_w + c[C_IW]
    if 0.0 < i_ref < pv[ILIM] or (i_ref >= pv[ILIM] and e_w < 0) or (i_ref <= 0 and e_w > 0):
        c[C_IW] += pv[KIW] * e_w * dt  # conditional integration: no wind-up
    i_ref = min(max(i_ref, 0.0), pv[ILIM])
    if i_ref == 0.0:
        c[C_II] = 0.0
        return math.nan  # pulse inhibit: no current wanted (a single-quadrant bridge)
    e_i = i_ref - i_meas
    vd0 = 2.0 * pv[VM] / math.pi
    v_ref = pv[KPI] * e_i + c[C_II] + pv[KE] * c[C_W] + ra * i_ref
    lo = vd0 * math.cos(pv[AMAX])
    hi = vd0 * math.cos(pv[AMIN])
    if lo < v_ref < hi or (v_ref >= hi and e_i < 0) or (v_ref <= lo and e_i > 0):
        c[C_II] += pv[KII] * e_i * dt
    v_ref = min(max(v_ref, lo), hi)
    return math.acos(v_ref / vd0)


@njit(cache=True, error_model="numpy")
def simulate_kernel(  # type: ignore[no-untyped-def]
    pv, sched, k_lo, k_hi, fs, n_sub, c, truth_every, va_mean, ia_mean, va_inst, ia_inst, truth, en
):
    """Integrate samples ``k_lo <= k < k_hi`` (each ``1/fs`` s), in place on ``c`` (carry).

    Sample ``k`` covers ``[k/fs, (k+1)/fs]`` and goes to index ``k - k_lo`` of the
    output arrays; a truth row is written at the end of every ``truth_every``-th
    sample, at index ``(k + 1) // truth_every - 1 - k_lo // truth_every``;
    ``k_lo`` must start a truth row.
    """
    ts = 1.0 / fs
    wmn = pv[WM]
    half = math.pi / wmn
    acc = np.zeros(3)
    seg_i = 0
    tr_i = 0.0
    tr_i2 = 0.0
    tr_va = 0.0
    tr_cond = 0.0
    for k in range(k_lo, k_hi):
        t_a = k * ts
        while seg_i + 1 < sched.shape[0] and sched[seg_i + 1, S_T] <= t_a:
            seg_i += 1
        seg = sched[seg_i]
        visc = seg[S_VISC]
        t0 = seg[S_CONST]
        ra = pv[RA0] * (1.0 + pv[ALPHA] * c[C_THW])
        acc[:] = 0.0
        h_sub = ts / n_sub
        cond_time = 0.0
        for j in range(n_sub):
            t = t_a + j * h_sub
            t_end = t_a + (j + 1) * h_sub if j + 1 < n_sub else (k + 1) * ts
            while t < t_end:
                t_hc = (c[C_HC_IDX] + 1.0) * half  # next half-cycle start
                t_ev = min(t_end, t_hc, c[C_TFIRE])
                if t_ev > t:
                    hc_before = acc[0]
                    cond_before = c[C_COND]
                    done = _piece(t, t_ev - t, c, pv, ra, visc, t0, acc, en)
                    c[C_HC_INT] += acc[0] - hc_before
                    if cond_before != 0.0:
                        cond_time += done
                    t += done
                    if t < t_ev:
                        # The current went to zero inside the piece. A pair commutated
                        # in below the EMF still has its gate pulse: re-check turn-on.
                        if c[C_ARMED] != 0.0:
                            c[C_ARMED] = 0.0
                            c[C_TFIRE] = t
                        continue
                t = t_ev
                if t >= t_hc:
                    # A new half-cycle: the controller decides its firing angle.
                    c[C_HC_IDX] += 1.0
                    c[C_ARMED] = 0.0
                    alpha = _control(c, pv, seg, ra)
                    c[C_HC_INT] = 0.0
                    m = c[C_HC_IDX]
                    c[C_FSIGN] = 1.0 if int(m) % 2 == 0 else -1.0
                    if math.isnan(alpha):
                        c[C_TFIRE] = math.inf
                        c[C_ALPHA] = math.nan  # not firing
                    else:
                        c[C_ALPHA] = alpha
                        c[C_TFIRE] = (m * math.pi + alpha) / wmn
                if t >= c[C_TFIRE]:
                    # Firing pulse of the pair whose voltage is positive in this half-cycle.
                    sgn = c[C_FSIGN]
                    v_pair = sgn * pv[VM] * math.sin(wmn * t)
                    emf = pv[KE] * c[C_W]
                    if c[C_COND] != 0.0:
                        c[C_SIGN] = sgn  # commutation: the incoming pair has the higher voltage
                        c[C_TFIRE] = math.inf
                        if v_pair <= emf:
                            c[C_ARMED] = 1.0  # the long pulse stays on if the current dies
                    elif v_pair > emf:
                        c[C_COND] = 1.0
                        c[C_SIGN] = sgn
                        c[C_TFIRE] = math.inf
                    elif emf >= pv[VM]:
                        c[C_TFIRE] = math.inf  # the EMF is above the mains peak
                    else:
                        # Long pulse: turn on when the rising pair voltage passes the EMF.
                        phase = wmn * t - c[C_HC_IDX] * math.pi
                        up = math.asin(max(emf / pv[VM], 0.0))
                        if phase < up - 1e-9:
                            c[C_TFIRE] = (c[C_HC_IDX] * math.pi + up) / wmn
                        elif phase <= math.pi - up:
                            c[C_COND] = 1.0  # at the crossing (within rounding)
                            c[C_SIGN] = sgn
                            c[C_TFIRE] = math.inf
                        else:
                            c[C_TFIRE] = math.inf  # past the peak: no conduction this half-cycle
        # Interval means and instantaneous values at the sample's end.
        o = k - k_lo  # output arrays hold this call's samples only
        ia_mean[o] = acc[0] / ts
        va_mean[o] = acc[2] / ts
        ia_inst[o] = c[C_I]
        if c[C_COND] != 0.0:
            v_src = c[C_SIGN] * pv[VM] * math.sin(wmn * (k + 1) * ts)
            di, _ = _derivs((k + 1) * ts, c[C_I], c[C_W], c[C_SIGN], True, pv, ra, visc, t0)
            va_inst[o] = v_src - pv[LCH] * di
        else:
            va_inst[o] = pv[KE] * c[C_W]
        # Thermal network, once per sample with the sample's mean losses.
        thermal_network_step(c, pv, ra * acc[1] / ts, c[C_W], t_a, ts)
        # Truth rows.
        tr_i += acc[0]
        tr_i2 += acc[1]
        tr_va += acc[2]
        tr_cond += cond_time
        r = (k + 1) // truth_every - 1 - k_lo // truth_every
        if (k + 1) % truth_every == 0 and r < truth.shape[0]:
            span = truth_every * ts
            row = truth[r]
            row[TR_T] = (k + 1) * ts
            row[TR_OMEGA] = c[C_W]
            row[TR_THETA_W] = c[C_THW]
            row[TR_THETA_C] = c[C_THC]
            row[TR_IA_MEAN] = tr_i / span
            row[TR_IA_RMS] = math.sqrt(tr_i2 / span)
            row[TR_TL] = visc * c[C_W] + (t0 if c[C_W] > 1e-9 else 0.0)
            row[TR_VA_MEAN] = tr_va / span
            row[TR_ALPHA] = c[C_ALPHA] * 180.0 / math.pi
            row[TR_CONDUCTING] = tr_cond / span
            row[TR_AMBIENT] = ambient_offset_k(pv, (k + 1) * ts)
            tr_i = 0.0
            tr_i2 = 0.0
            tr_va = 0.0
            tr_cond = 0.0
