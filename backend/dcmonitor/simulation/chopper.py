"""The PWM chopper (H-bridge) drive plant, integrated in numba (model.md §2, §9).

A four-quadrant H-bridge on a stiff DC link ``Vdc`` feeds the armature
(optional smoothing choke ``Lch`` outside the motor, ``va`` measured at the
motor terminals); mechanics, load and thermal truth are those of ``drive.py``
(its plant-vector layout, :func:`drive.thermal_network_step` once per sample),
the load's constant part reactive in both directions of rotation::

    bridge (legs A, B at vA, vB in {0, Vdc}):  v = vA - vB
    conducting:  (La + Lch) di/dt = v - Ra(theta_w)*i - ke*omega
                 va (motor terminals) = v - Lch*di/dt
    blocked:     i = 0,  va = ke*omega
    J domega/dt = kt*i - b_m*omega - c*omega - T0*sign(omega)

Modulation: unipolar (three-level), regular-sampled, against a symmetric
triangle carrier of frequency ``f`` (period ``T``) on true time, never on the
gateway's clock. Carrier period ``n`` starts at the triangle's peak at
``t_n = (n - phase) T``; the modulation index ``m`` (-1..1) is fixed there for
the period, and each leg's upper switch is commanded on around the valley::

    leg A:  |t - t_n - T/2| < d_A T/2,  d_A = (1 + m)/2
    leg B:  |t - t_n - T/2| < d_B T/2,  d_B = (1 - m)/2

so ``v = sign(m) Vdc`` in two pulses a period (ripple at ``2 f``) and the mean
of ``v`` is ``m Vdc``. Dead time: after every commanded leg transition both
switches of the leg stay off for ``t_d``, and the freewheeling diode the
current selects sets the leg (current out of leg A, ``i > 0``: ``vA = 0``,
``i < 0``: ``vA = Vdc``; leg B mirrored: ``i > 0``: ``vB = Vdc``, ``i < 0``:
``vB = 0``). A current that reaches zero while a leg is off stays zero, the
bridge blocked, until the dead time ends, unless the diodes let the EMF drive
it the other way (both directions are checked). With the current of one sign
and at constant speed, the transition whose incoming switch would carry the
current is delayed by ``t_d`` in each leg, the other not::

    mean va = m Vdc - sign(i) 2 t_d f Vdc            (no pulse shorter than t_d)
    ripple (peak to peak) = Vdc |m| (1 - |m|) / (2 (La + Lch) f)   (ripple << mean)

Controller: ``drive.py``'s cascade, executed at each carrier period's start on
the true speed and the previous period's mean current: speed reference ramp,
speed PI with conditional integration giving a current reference within
``+-ILIM`` (negative: the drive brakes into the DC link), current PI with EMF
feed-forward giving ``v_ref``, and ``m = v_ref / Vdc`` within +-1. A segment's
``duty`` sets ``m`` open loop; a disabled segment turns every switch off from
the next period on (the current decays through the diodes into the DC link).

Integration: RK4 split exactly at every switching instant, dead-time end,
carrier period start and sample end, and at a current zero in a dead time
(located on the Hermite interpolant), with pieces of at most ``1/(fs n_sub)``.
Energy accumulators as in ``drive.py``; the source is the DC link.

Units: s, A, V, rad/s, K (rises above ambient), W, J.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from dcmonitor.simulation import drive as dk

# Carry slots after the thyristor kernel's (whose C_I, C_W, C_THW, C_THC, C_WREF, C_IW, C_II
# the chopper shares): carrier period index, int ia dt over the period (A*s), the period's
# modulation index (NaN: off), per leg the commanded state (1 upper, 0 lower, -1 off), the
# dead time's end (s) and the upper switch's commanded on interval (s).
(C_PIDX, C_PINT, C_M, C_CMD_A, C_CMD_B, C_DEAD_A, C_DEAD_B, C_RISE_A, C_FALL_A, C_RISE_B,
 C_FALL_B) = range(dk.N_CARRY, dk.N_CARRY + 11)  # fmt: skip
N_CARRY = dk.N_CARRY + 11

W_REST = 1e-9  # rad/s: below this the shaft is at rest and the reactive load holds it


def init_carry(c: NDArray[np.float64], pv: NDArray[np.float64]) -> None:
    """Set the chopper's slots of a fresh carry: all switches off until the first period."""
    c[C_PIDX] = math.ceil(pv[dk.PHASE]) - 1.0  # the first period starts at t >= 0
    c[C_PINT] = 0.0
    c[C_M] = math.nan
    c[C_CMD_A] = c[C_CMD_B] = -1.0
    c[C_DEAD_A] = c[C_DEAD_B] = 0.0
    c[C_RISE_A] = c[C_FALL_A] = c[C_RISE_B] = c[C_FALL_B] = math.inf


@njit(cache=True, error_model="numpy")
def _model(pv, ra, visc, t0):  # type: ignore[no-untyped-def]
    """The piece's constants: (Ra, ke, kt, b_m + c, T0, 1/(La + Lch), 1/J)."""
    return (
        ra,
        pv[dk.KE],
        pv[dk.KT],
        pv[dk.BM] + visc,
        t0,
        1.0 / (pv[dk.LA] + pv[dk.LCH]),
        1.0 / pv[dk.JM],
    )


@njit(cache=True, error_model="numpy")
def _derivs(i, w, v, cond, mp):  # type: ignore[no-untyped-def]
    """(di/dt, domega/dt) at bridge voltage ``v`` (ignored when blocked); ``mp``: :func:`_model`."""
    di = (v - mp[0] * i - mp[1] * w) * mp[5] if cond else 0.0
    torque = mp[2] * i - mp[3] * w
    t0 = mp[4]
    if w > W_REST:
        torque -= t0
    elif w < -W_REST:
        torque += t0
    elif torque > t0:  # at rest a reactive load only holds the shaft
        torque -= t0
    elif torque < -t0:
        torque += t0
    else:
        torque = 0.0
    return di, torque * mp[6]


@njit(cache=True, error_model="numpy")
def _load(w, visc, t0):  # type: ignore[no-untyped-def]
    """Load torque at speed ``w`` when moving, N*m (the reactive part opposes the motion)."""
    if w > W_REST:
        return visc * w + t0
    if w < -W_REST:
        return visc * w - t0
    return visc * w


@njit(cache=True, error_model="numpy")
def _rk4(i, w, h, v, cond, mp):  # type: ignore[no-untyped-def]
    """One RK4 step; also returns the derivatives at its start."""
    a1, b1 = _derivs(i, w, v, cond, mp)
    a2, b2 = _derivs(i + 0.5 * h * a1, w + 0.5 * h * b1, v, cond, mp)
    a3, b3 = _derivs(i + 0.5 * h * a2, w + 0.5 * h * b2, v, cond, mp)
    a4, b4 = _derivs(i + h * a3, w + h * b3, v, cond, mp)
    i1 = i + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    w1 = w + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    if (w > W_REST and w1 < 0.0) or (w < -W_REST and w1 > 0.0):
        if abs(mp[2] * i1) <= mp[4]:
            w1 = 0.0  # the shaft stops inside the step and the load holds it
    return i1, w1, a1, b1


@njit(cache=True, error_model="numpy")
def _leg_v(state, d, sign, vdc):  # type: ignore[no-untyped-def]
    """A leg's voltage: upper on (1), lower on (0) or off (-1, the diode of current ``d``).

    ``sign``: +1 for leg A (the current ``i > 0`` leaves it), -1 for leg B.
    """
    if state > 0.0:
        return vdc
    if state == 0.0 or d * sign > 0.0:
        return 0.0
    return vdc


@njit(cache=True, error_model="numpy")
def _bridge(c, pv, t, i, w):  # type: ignore[no-untyped-def]
    """(conducting, bridge voltage v, current direction d set by the diodes or 0) at ``t``."""
    vdc = pv[dk.VDC]
    sa = -1.0 if t < c[C_DEAD_A] else c[C_CMD_A]
    sb = -1.0 if t < c[C_DEAD_B] else c[C_CMD_B]
    if sa >= 0.0 and sb >= 0.0:
        return True, vdc * (sa - sb), 0.0
    if i > 0.0:
        d = 1.0
    elif i < 0.0:
        d = -1.0
    else:  # no current: does either diode path let the EMF or the link drive one?
        e = pv[dk.KE] * w
        if _leg_v(sa, 1.0, 1.0, vdc) - _leg_v(sb, 1.0, -1.0, vdc) > e:
            d = 1.0
        elif _leg_v(sa, -1.0, 1.0, vdc) - _leg_v(sb, -1.0, -1.0, vdc) < e:
            d = -1.0
        else:
            return False, 0.0, 0.0
    return True, _leg_v(sa, d, 1.0, vdc) - _leg_v(sb, d, -1.0, vdc), d


@njit(cache=True, error_model="numpy")
def _piece(t, h, c, pv, mp, visc, acc, en):  # type: ignore[no-untyped-def]
    """Integrate one piece [t, t+h] without switching inside; accumulate interval sums.

    ``mp``: the constants of :func:`_model`; ``visc``: the viscous load, N*m*s/rad;
    ``acc``: [int ia dt, int ia^2 dt, int va dt, conducting time] over the present
    sample; ``en``: energy accumulators. Returns the length actually integrated
    (shorter if the current reached zero in a dead time).
    """
    i0 = c[dk.C_I]
    w0 = c[dk.C_W]
    cond, v, d = _bridge(c, pv, t, i0, w0)
    i1, w1, di0, dw0 = _rk4(i0, w0, h, v, cond, mp)
    if d * i1 < 0.0:
        # Current zero in a dead time: locate it on the Hermite interpolant, redo to it.
        d1, _ = _derivs(i1, w1, v, cond, mp)
        lo = 0.0
        hi = 1.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if d * dk._hermite(i0, i1, di0, d1, h, mid) > 0.0:
                lo = mid
            else:
                hi = mid
        h = hi * h
        i1, w1, di0, dw0 = _rk4(i0, w0, h, v, cond, mp)
        i1 = 0.0
    di1, dw1 = _derivs(i1, w1, v, cond, mp)
    # Simpson with the Hermite midpoint: fifth-order sums over the piece.
    im = 0.5 * (i0 + i1) + h * (di0 - di1) / 8.0
    wm = 0.5 * (w0 + w1) + h * (dw0 - dw1) / 8.0
    q = 0.5 * h * (i0 + i1) + h * h * (di0 - di1) / 12.0
    acc[0] += q
    i2 = h / 6.0 * (i0 * i0 + 4.0 * im * im + i1 * i1)
    acc[1] += i2
    c[C_PINT] += q
    ke = pv[dk.KE]
    if cond:
        acc[2] += v * h - pv[dk.LCH] * (i1 - i0)
        acc[3] += h
        en[dk.E_SOURCE] += v * q
    else:
        acc[2] += ke * (0.5 * h * (w0 + w1) + h * h * (dw0 - dw1) / 12.0)
    en[dk.E_COPPER] += mp[0] * i2
    en[dk.E_EMF] += ke * h / 6.0 * (w0 * i0 + 4.0 * wm * im + w1 * i1)
    en[dk.E_FRICTION] += pv[dk.BM] * h / 6.0 * (w0 * w0 + 4.0 * wm * wm + w1 * w1)
    t0 = mp[4]
    tl0 = _load(w0, visc, t0)
    tlm = _load(wm, visc, t0)
    tl1 = _load(w1, visc, t0)
    en[dk.E_LOAD] += h / 6.0 * (tl0 * w0 + 4.0 * tlm * wm + tl1 * w1)
    c[dk.C_I] = i1
    c[dk.C_W] = w1
    return h


@njit(cache=True, error_model="numpy")
def _control(c, pv, seg, ra, dt):  # type: ignore[no-untyped-def]
    """Modulation index for the carrier period starting now (NaN: all switches off)."""
    i_meas = c[C_PINT] / dt
    if seg[dk.S_ON] == 0.0:
        c[dk.C_IW] = 0.0
        c[dk.C_II] = 0.0
        c[dk.C_WREF] = c[dk.C_W]
        return math.nan
    if not math.isnan(seg[dk.S_DUTY]):  # open loop
        return min(max(seg[dk.S_DUTY], -1.0), 1.0)
    # Speed reference ramps towards the segment's target.
    step = pv[dk.RAMP] * dt
    c[dk.C_WREF] += min(max(seg[dk.S_WREF] - c[dk.C_WREF], -step), step)
    e_w = c[dk.C_WREF] - c[dk.C_W]
    lim = pv[dk.ILIM]
    i_ref = pv[dk.KPW] * e_w + c[dk.C_IW]
    if -lim < i_ref < lim or (i_ref >= lim and e_w < 0) or (i_ref <= -lim and e_w > 0):
        c[dk.C_IW] += pv[dk.KIW] * e_w * dt  # conditional integration: no wind-up
    i_ref = min(max(i_ref, -lim), lim)
    e_i = i_ref - i_meas
    vdc = pv[dk.VDC]
    v_ref = pv[dk.KPI] * e_i + c[dk.C_II] + pv[dk.KE] * c[dk.C_W] + ra * i_ref
    if -vdc < v_ref < vdc or (v_ref >= vdc and e_i < 0) or (v_ref <= -vdc and e_i > 0):
        c[dk.C_II] += pv[dk.KII] * e_i * dt
    return min(max(v_ref, -vdc), vdc) / vdc


@njit(cache=True, error_model="numpy")
def _on_interval(duty, mid, tc):  # type: ignore[no-untyped-def]
    """Commanded on interval of a leg's upper switch in the period centred at ``mid``, s."""
    if duty >= 1.0:
        return -math.inf, math.inf  # on throughout: no edge at the period's ends
    if math.isnan(duty) or duty <= 0.0:
        return math.inf, math.inf  # off throughout (NaN: the bridge is switched off)
    return mid - 0.5 * duty * tc, mid + 0.5 * duty * tc


@njit(cache=True, error_model="numpy")
def _next_edge(c, rise, fall, dead, t):  # type: ignore[no-untyped-def]
    """The leg's next event after ``t``: a commanded transition or its dead time's end."""
    e = math.inf
    if t < c[rise]:
        e = c[rise]
    elif t < c[fall]:
        e = c[fall]
    if t < c[dead] < e:
        e = c[dead]
    return e


@njit(cache=True, error_model="numpy")
def _command(c, cmd, rise, fall, dead, t, td):  # type: ignore[no-untyped-def]
    """Apply the leg's command at ``t``; a change starts a dead time."""
    if math.isnan(c[C_M]):
        new = -1.0
    elif c[rise] <= t < c[fall]:
        new = 1.0
    else:
        new = 0.0
    if new != c[cmd]:
        c[cmd] = new
        c[dead] = t + td


@njit(cache=True, error_model="numpy")
def simulate_chopper_kernel(  # type: ignore[no-untyped-def]
    pv, sched, k_lo, k_hi, fs, n_sub, c, truth_every, va_mean, ia_mean, va_inst, ia_inst, truth, en
):
    """Integrate samples ``k_lo <= k < k_hi`` (each ``1/fs`` s), in place on ``c`` (carry).

    The arguments and outputs are those of :func:`drive.simulate_kernel` (``c``
    has :data:`N_CARRY` slots, see :func:`init_carry`); the truth's firing angle
    is NaN and its conducting fraction is the time the bridge is not blocked.
    """
    ts = 1.0 / fs
    h_max = ts / n_sub
    tc = 1.0 / pv[dk.FPWM]
    td = pv[dk.TDEAD]
    phase = pv[dk.PHASE]
    acc = np.zeros(4)
    seg_i = 0
    tr_i = 0.0
    tr_i2 = 0.0
    tr_va = 0.0
    tr_cond = 0.0
    for k in range(k_lo, k_hi):
        t_a = k * ts
        t_b = (k + 1) * ts
        while seg_i + 1 < sched.shape[0] and sched[seg_i + 1, dk.S_T] <= t_a:
            seg_i += 1
        seg = sched[seg_i]
        visc = seg[dk.S_VISC]
        t0 = seg[dk.S_CONST]
        ra = pv[dk.RA0] * (1.0 + pv[dk.ALPHA] * c[dk.C_THW])
        mp = _model(pv, ra, visc, t0)
        acc[:] = 0.0
        t = t_a
        while t < t_b:
            t_period = (c[C_PIDX] + 1.0 - phase) * tc
            t_ev = min(t_b, t + h_max, t_period)
            t_ev = min(t_ev, _next_edge(c, C_RISE_A, C_FALL_A, C_DEAD_A, t))
            t_ev = min(t_ev, _next_edge(c, C_RISE_B, C_FALL_B, C_DEAD_B, t))
            if t_ev > t:
                done = _piece(t, t_ev - t, c, pv, mp, visc, acc, en)
                if done < t_ev - t:
                    t += done  # the current stopped in a dead time: the bridge blocks
                    continue
                t = t_ev
            if t >= t_period:
                # A new carrier period: the controller sets its modulation index.
                c[C_PIDX] += 1.0
                m = _control(c, pv, seg, ra, tc)
                c[C_PINT] = 0.0
                c[C_M] = m
                mid = (c[C_PIDX] - phase + 0.5) * tc
                c[C_RISE_A], c[C_FALL_A] = _on_interval(0.5 * (1.0 + m), mid, tc)
                c[C_RISE_B], c[C_FALL_B] = _on_interval(0.5 * (1.0 - m), mid, tc)
            _command(c, C_CMD_A, C_RISE_A, C_FALL_A, C_DEAD_A, t, td)
            _command(c, C_CMD_B, C_RISE_B, C_FALL_B, C_DEAD_B, t, td)
        # Interval means and instantaneous values at the sample's end.
        o = k - k_lo  # output arrays hold this call's samples only
        ia_mean[o] = acc[0] / ts
        va_mean[o] = acc[2] / ts
        ia_inst[o] = c[dk.C_I]
        cond, v, _ = _bridge(c, pv, t_b, c[dk.C_I], c[dk.C_W])
        if cond:
            di, _ = _derivs(c[dk.C_I], c[dk.C_W], v, True, mp)
            va_inst[o] = v - pv[dk.LCH] * di
        else:
            va_inst[o] = pv[dk.KE] * c[dk.C_W]
        # Thermal network, once per sample with the sample's mean losses.
        dk.thermal_network_step(c, pv, ra * acc[1] / ts, c[dk.C_W], t_a, ts)
        # Truth rows.
        tr_i += acc[0]
        tr_i2 += acc[1]
        tr_va += acc[2]
        tr_cond += acc[3]
        r = (k + 1) // truth_every - 1 - k_lo // truth_every
        if (k + 1) % truth_every == 0 and r < truth.shape[0]:
            span = truth_every * ts
            row = truth[r]
            row[dk.TR_T] = t_b
            row[dk.TR_OMEGA] = c[dk.C_W]
            row[dk.TR_THETA_W] = c[dk.C_THW]
            row[dk.TR_THETA_C] = c[dk.C_THC]
            row[dk.TR_IA_MEAN] = tr_i / span
            row[dk.TR_IA_RMS] = math.sqrt(tr_i2 / span)
            row[dk.TR_TL] = _load(c[dk.C_W], visc, t0)
            row[dk.TR_VA_MEAN] = tr_va / span
            row[dk.TR_ALPHA] = math.nan  # no firing angle
            row[dk.TR_CONDUCTING] = tr_cond / span
            row[dk.TR_AMBIENT] = dk.ambient_offset_k(pv, t_b)
            tr_i = 0.0
            tr_i2 = 0.0
            tr_va = 0.0
            tr_cond = 0.0
