"""Implausible samples: caught from the innovations, and held rather than believed (numba).

A current channel can fail in ways that stay finite and below the front end's
full scale: frozen at a value, flat-topped at a level below ``current_clip_a``,
its sign reversed, or dropped to zero while the voltage stays. An EKF trusts such
samples and explains them with a state far from the motor's (a frozen 0 A at
220 V reads as a motor coasting at 235 rad/s). The kernel therefore judges the
samples in windows of ``window_s`` (0.25 s):

- ``nis``: the window mean of the normalised innovation squared
  ``y^2 / S`` with ``S = P-[0,0] + R/h``, the filter's own variance of the
  innovation ``y``. An abrupt fault throws it far above anything a healthy
  drive gives;
- ``stuck``: the fraction of samples that repeat the previous current bit for bit
  while the filter expected the current to move on by more than
  ``stuck_step_a`` (a repeated sample's innovation is minus the predicted step):
  frozen channels and flat tops;
- ``frozen``: the longest run of bit-identical current samples over which the
  voltage moved by more than ``frozen_voltage_v``.

Any of them above its threshold (the innovation check only once ``grace_s`` has
passed since a start, a gap or a step longer than the electrical time constant
``La/Ra0``, whose course of the current the samples do not resolve) starts a *hold*: the
state goes back to the last good one (kept at the end of each passing window, the
older of the last two, which predates a fault that began below the thresholds in
the window before) and is carried as a prediction (:mod:`.prediction`), without
corrections. A window whose NIS sum alone passes the threshold is judged at once,
so a gross fault is held within milliseconds.

During the hold a one-state check filter follows the current with the held speed
and temperature, and each window is judged against the held state; it fails if

- ``frozen`` fires, or ``stuck`` is above half its threshold;
- the check filter's ``nis`` is above ``nis_off``;
- the window's DC balance ``mean u = ke w + Ra mean i`` (the ``L di/dt`` of interval
  means averages out) asks for a speed ``w_dc`` that the held speed ``w`` cannot
  have reached, by more than ``dc_current_a`` of DC current: not slower (a
  coast-down or a stop), and not driven by current of the right sign. Then either
  no current flows (``zero``: a voltage no reachable EMF balances) or it brakes
  where the speed would have to rise (``sign``).

Unless frozen, zero or sign fire, the held speed follows ``w_dc`` (upwards at most
as fast as the measured current can accelerate the rotor, and not while samples are
stuck at all, whose clipped current biases the balance upwards): a glitch during a speed
change does not hold the filter for ever, and no state can run away. A hold still
failing ``persist_s`` after it began is *flagged*; every check passing for
``clear_s`` ends it, and the filter resumes with enlarged variances as after a gap.
Units: s, A, V, rad/s; NIS and fractions are 1.
"""

from __future__ import annotations

from numba import njit

from dcmonitor.estimation.layout import (
    ALPHA,
    CARRY_FROZEN_MAX,
    CARRY_I2_AVG,
    CARRY_NIS_MAX,
    CARRY_SNAP_A,
    CARRY_SNAP_B,
    CARRY_STUCK_MAX,
    CARRY_W_AVG,
    DQ_END_FLAG_T,
    DQ_END_GOOD_T,
    DQ_END_REASON,
    DQ_END_T,
    DQ_FLAG,
    DQ_FLAG_T,
    DQ_GOOD_T,
    DQ_GRACE_T,
    DQ_HOLD_T,
    DQ_LAST,
    DQ_NSNAP,
    DQ_PASS_T,
    DQ_PASSING,
    DQ_RANGE_UNTIL,
    DQ_REASON,
    JM,
    KE,
    KT,
    N_MAX,
    PL_CLEAR_S,
    PL_DC_A,
    PL_ENABLED,
    PL_FROZEN_S,
    PL_NIS_OFF,
    PL_NIS_ON,
    PL_PERSIST_S,
    PL_RANGE_HOLD_S,
    PL_RISE_MAX_STRICT,
    PL_RISE_MIN_STRICT,
    PL_STUCK_ON,
    RA0,
    REASON_FLAT,
    REASON_FROZEN,
    REASON_NIS,
    REASON_RANGE,
    REASON_SIGN,
    REASON_ZERO,
    SNAP_I2,
    SNAP_P,
    SNAP_SIZE,
    SNAP_T,
    SNAP_W,
    SNAP_X,
)
from dcmonitor.estimation.prediction import hold_begin, hold_end


@njit(cache=True, error_model="numpy")
def _keep_good(x, pm, carry, tk):  # type: ignore[no-untyped-def]
    """Keep the present state as the newest good one (the previous newest becomes the older)."""
    a = CARRY_SNAP_A
    b = CARRY_SNAP_B
    for i in range(SNAP_SIZE):
        carry[a + i] = carry[b + i]
    carry[b + SNAP_T] = tk
    carry[b + SNAP_I2] = carry[CARRY_I2_AVG]
    carry[b + SNAP_W] = carry[CARRY_W_AVG]
    for i in range(N_MAX):
        carry[b + SNAP_X + i] = x[i]
        for j in range(N_MAX):
            carry[b + SNAP_P + N_MAX * i + j] = pm[i, j]
    carry[DQ_NSNAP] = min(carry[DQ_NSNAP] + 1.0, 2.0)


@njit(cache=True, error_model="numpy")
def _reach(p, i, dt):  # type: ignore[no-untyped-def]
    """How far (rad/s) the current ``i`` (A) can accelerate the rotor in ``dt`` s, kt |i| dt / J,
    at least 0.1 rad/s."""
    return max(p[KT] * abs(i) * dt / p[JM], 0.1)


@njit(cache=True, error_model="numpy")
def evaluate_window(  # type: ignore[no-untyped-def]
    x, pm, n, p, p0, qc, carry, pl, obs_a, tk, ik, trusted, held,
    nis_sum, nis_n, stuck_n, win_n, frozen_s, sum_u, sum_i, win_s, range_n,
):  # fmt: skip
    """Judge the window ending at ``tk`` and start, flag or end a hold.

    ``held``: whether the window's samples were held; the sums are the window's
    (``nis`` of the filter, or of the check filter while held; ``sum_u``, ``sum_i``
    over the trusted held samples). ``x``, ``pm`` and ``carry`` change in place;
    returns whether the next samples are held.
    """
    nis = nis_sum / nis_n if nis_n > 0 else 0.0
    stuck = stuck_n / win_n if win_n > 0 else 0.0
    carry[CARRY_NIS_MAX] = max(carry[CARRY_NIS_MAX], nis)
    carry[CARRY_STUCK_MAX] = max(carry[CARRY_STUCK_MAX], stuck)
    carry[CARRY_FROZEN_MAX] = max(carry[CARRY_FROZEN_MAX], frozen_s)
    fired = 0
    if frozen_s >= pl[PL_FROZEN_S]:
        fired |= REASON_FROZEN
    if not held:
        if stuck > pl[PL_STUCK_ON]:
            fired |= REASON_FLAT
        if nis > pl[PL_NIS_ON] and tk >= carry[DQ_GRACE_T]:
            fired |= REASON_NIS
        if range_n > 0 and tk >= carry[DQ_GRACE_T]:
            fired |= REASON_RANGE
            carry[DQ_RANGE_UNTIL] = tk + pl[PL_RANGE_HOLD_S]
        carry[DQ_LAST] = fired
        if fired != 0 and pl[PL_ENABLED] != 0.0:
            nsnap = carry[DQ_NSNAP]
            base = CARRY_SNAP_A if nsnap >= 2.0 else (CARRY_SNAP_B if nsnap >= 1.0 else -1)
            hold_begin(x, pm, p, p0, qc, carry, base, tk, ik, trusted)
            if fired & REASON_RANGE:
                # The last good state was already pushed towards the widened bound by these
                # samples: it is held inside the range before the Ra0 uncertainty.
                x[2] = min(max(x[2], pl[PL_RISE_MIN_STRICT]), pl[PL_RISE_MAX_STRICT])
            carry[DQ_REASON] = fired
            return True
        # Every window that passes is kept; a hold goes back to the older of the last two,
        # which predates a fault that began below the thresholds in the window before.
        _keep_good(x, pm, carry, tk)
        return False
    # Held: judged against the held state.
    if stuck > 0.5 * pl[PL_STUCK_ON]:
        fired |= REASON_FLAT
    if tk < carry[DQ_RANGE_UNTIL]:
        # The held state cannot tell whether the samples still ask for a temperature the
        # winding cannot have: a range hold lasts its time, then the filter tries again.
        fired |= REASON_RANGE
    if nis > pl[PL_NIS_OFF]:
        fired |= REASON_NIS
    if nis_n > 0:
        # The speed the window's DC balance asks for, u = ke w + Ra i (the L di/dt of interval
        # means averages out), against the speeds the held one can have reached.
        mean_u = sum_u / nis_n
        mean_i = sum_i / nis_n
        ra = p[RA0] * (1.0 + p[ALPHA] * x[2])
        w = x[1]
        w_dc = (mean_u - ra * mean_i) / p[KE]
        dw = w_dc - w
        driven = abs(mean_i) >= obs_a and mean_i * dw > 0.0  # by current of the right sign
        if abs(dw) * p[KE] > pl[PL_DC_A] * ra:
            if w_dc * w >= 0.0 and abs(w_dc) < abs(w):
                pass  # slower: a coast-down (or a stop) while the samples were held
            elif driven:
                # Faster, with the torque for it: at most as fast as that current accelerates.
                dw = max(-1.0, min(1.0, dw / _reach(p, mean_i, win_s))) * _reach(p, mean_i, win_s)
            elif abs(mean_i) < obs_a:
                fired |= REASON_ZERO  # a voltage no reachable EMF balances, and no current
            else:
                fired |= REASON_SIGN  # the current brakes where the speed would have to rise
        # The held speed follows the drive: a glitch does not hold for ever. Not while the
        # samples are frozen, lost or reversed, nor upwards while any are stuck (a tenth of
        # the threshold: clipped current biases the balance up); stuck samples are judged
        # with the held speed, so they do not stop it slowing down (an abrupt stop would
        # hold for ever).
        slower = abs(w + dw) <= abs(w)
        if fired & (REASON_FROZEN | REASON_SIGN | REASON_ZERO) == 0 and (
            slower or stuck <= 0.1 * pl[PL_STUCK_ON]
        ):
            x[1] = w + dw
    carry[DQ_LAST] = fired
    if fired != 0:
        carry[DQ_REASON] = float(int(carry[DQ_REASON]) | fired)
        carry[DQ_PASSING] = 0.0
        if carry[DQ_FLAG] == 0.0 and tk - carry[DQ_HOLD_T] >= pl[PL_PERSIST_S]:
            carry[DQ_FLAG] = 1.0
            carry[DQ_FLAG_T] = tk
        return True
    if carry[DQ_PASSING] == 0.0:
        carry[DQ_PASSING] = 1.0
        carry[DQ_PASS_T] = tk
    if tk - carry[DQ_PASS_T] >= pl[PL_CLEAR_S]:
        if carry[DQ_FLAG] != 0.0:  # a flagged episode ends: kept for the caller's events
            carry[DQ_END_T] = tk
            carry[DQ_END_GOOD_T] = carry[DQ_GOOD_T]
            carry[DQ_END_FLAG_T] = carry[DQ_FLAG_T]
            carry[DQ_END_REASON] = carry[DQ_REASON]
        # No grace: the held state has just been shown to explain the samples.
        hold_end(x, pm, n, p, p0, carry, tk, ik, trusted)
        carry[DQ_REASON] = 0.0
        return False
    return True
