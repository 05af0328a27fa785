"""What a repeating duty does to the armature: the cyclic steady state of the thermal model,
the time to a threshold at that duty, and how much the duty may grow (model.md §2, §7).

A duty is a sequence of segments, each ``dt`` s long with a constant heating-equivalent
current (its mean square, A²) and speed (its mean |w| and mean w², rad/s). Within a
segment the rise obeys ``H dtheta/dt = a - c*theta`` with constant coefficients, so a
segment maps the rise at its start affinely onto the rise at its end::

    theta_end = e*theta_start + b,   e = exp(-c*dt/H),   b = a*(1 - e)/c

and so does the whole period: ``theta(P) = A*theta(0) + B``. Repeated, the duty settles
where ``theta = A*theta + B`` (``A < 1``): the cyclic steady state. Cycle ``n`` from a
present rise ``theta0`` passes the segment boundaries at ``theta*_k + A**n * E_k *
(theta0 - theta*_0)``, so the first crossing of a threshold is found in closed form, per
boundary, without simulating the cycles. Within a segment the rise is monotone: the
crossing inside it is exact too. Pure: arrays in, numbers out; rises in K above ambient,
times in s, currents in A.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.physics.thermal import _time_to_reach

FloatArray = NDArray[np.float64]
#: Cycles simulated one after another when the duty runs away (no steady state).
_MAX_RUNAWAY_CYCLES = 100_000
_MAX_SCALE = 1e3  # a duty 1000 times the present one: "no practical limit"


@dataclass(frozen=True)
class DutyProfile:
    """The duty's segments: durations ``dt_s`` (s), mean squared current ``i2_a2`` (A²),
    mean |speed| ``w_abs_rad_s`` and mean squared speed ``w2`` ((rad/s)²)."""

    dt_s: FloatArray
    i2_a2: FloatArray
    w_abs_rad_s: FloatArray
    w2: FloatArray

    @property
    def period_s(self) -> float:
        return float(self.dt_s.sum())

    @classmethod
    def from_samples(cls, t_s: FloatArray, current_rms_a: FloatArray, speed_rad_s: FloatArray,
                     segment_s: float = 10.0) -> DutyProfile:  # fmt: skip
        """Segments of about ``segment_s`` from rows stamped ``t_s`` (each row stands for
        the interval up to its stamp) with their RMS current and speed: the heating and the
        cooling are averaged as the model sums them (I², |w|, w²)."""
        t = np.asarray(t_s, dtype=np.float64)
        if t.size < 2:
            raise ValueError("t_s: a duty needs at least two rows")
        if not np.all(np.diff(t) > 0):
            raise ValueError("t_s: rows must be in increasing time order")
        dt = np.diff(t, prepend=t[0] - np.median(np.diff(t)))
        i2 = np.asarray(current_rms_a, dtype=np.float64) ** 2
        w = np.abs(np.asarray(speed_rad_s, dtype=np.float64))
        edges = np.floor((t - t[0]) / segment_s).astype(np.int64)
        _, first = np.unique(edges, return_index=True)
        seg_dt = np.add.reduceat(dt, first)

        def mean(x: FloatArray) -> FloatArray:
            return np.add.reduceat(x * dt, first) / seg_dt

        return cls(seg_dt, mean(i2), mean(w), mean(w * w))

    def scaled(self, factor: float) -> DutyProfile:
        """The same duty with every current times ``factor`` (its squares times factor²)."""
        return DutyProfile(self.dt_s, self.i2_a2 * factor * factor, self.w_abs_rad_s, self.w2)


@dataclass(frozen=True)
class DutyForecast:
    """What repeating the duty does, from the present rise.

    ``cycle_peak_rise_k``/``cycle_min_rise_k``: the cyclic steady state's highest and lowest
    rise (K; ``math.inf``: runaway, no steady state). ``time_to_warning_s``,
    ``time_to_trip_s``: until the rise first reaches the threshold (s; 0: already there;
    ``math.inf``: never). ``duty_scale_limit``: the largest factor on the duty's currents
    whose cyclic peak stays below the trip rise (below 1: the duty must shrink; at most
    1000). ``t_s``/``rise_k``: the projected rise at the segment boundaries from now."""

    period_s: float
    cycle_peak_rise_k: float
    cycle_min_rise_k: float
    time_to_warning_s: float
    time_to_trip_s: float
    duty_scale_limit: float
    t_s: FloatArray
    rise_k: FloatArray


@njit(cache=True)
def _segments(p_ra0: float, p_alpha: float, p_k0: float, p_kt: float, p_kir: float,
              p_h: float, dt: FloatArray, i2: FloatArray, w_abs: FloatArray,
              w2: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """Per segment: ``a`` (W), ``c`` (W/K), ``e`` and ``b`` of its affine map."""
    n = dt.size
    a = np.empty(n)
    c = np.empty(n)
    e = np.empty(n)
    b = np.empty(n)
    for k in range(n):
        a[k] = i2[k] * p_ra0 + p_kir * w2[k]
        c[k] = p_k0 * (1.0 + p_kt * w_abs[k]) - i2[k] * p_ra0 * p_alpha
        x = -c[k] * dt[k] / p_h
        e[k] = math.exp(min(x, 700.0))
        phi = 1.0 if x == 0.0 else math.expm1(min(x, 700.0)) / x
        b[k] = a[k] * (dt[k] / p_h) * phi  # a*(1-e)/c, and a*dt/H as c -> 0
    return a, c, e, b


@njit(cache=True)
def _boundaries(e: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``E_k``, ``F_k`` with ``theta_k = E_k*theta_0 + F_k`` at boundary k (0..n)."""
    n = e.size
    big_e = np.empty(n + 1)
    big_f = np.empty(n + 1)
    big_e[0], big_f[0] = 1.0, 0.0
    for k in range(n):
        big_e[k + 1] = big_e[k] * e[k]
        big_f[k + 1] = e[k] * big_f[k] + b[k]
    return big_e, big_f


def _coefficients(p: MotorParameters, d: DutyProfile) -> tuple[FloatArray, ...]:
    return _segments(p.Ra0, p.alpha, p.k0, p.kT, p.k_ir, p.H, d.dt_s, d.i2_a2, d.w_abs_rad_s,
                     d.w2)  # fmt: skip


def cycle_peak_rise_k(p: MotorParameters, duty: DutyProfile) -> float:
    """The highest rise of the duty's cyclic steady state, K (``math.inf``: runaway)."""
    _, _, e, b = _coefficients(p, duty)
    big_e, big_f = _boundaries(e, b)
    if big_e[-1] >= 1.0 or not np.isfinite(big_f[-1]):
        return math.inf
    theta0 = big_f[-1] / (1.0 - big_e[-1])
    return float(np.max(big_e * theta0 + big_f))


def duty_scale_limit(p: MotorParameters, duty: DutyProfile, trip_rise_k: float) -> float:
    """The largest factor on the duty's currents whose cyclic peak stays at or below
    ``trip_rise_k`` (bisection: the peak grows with the factor); at most 1000."""
    if cycle_peak_rise_k(p, duty.scaled(0.0)) >= trip_rise_k:
        return 0.0
    hi = 1.0
    while cycle_peak_rise_k(p, duty.scaled(hi)) < trip_rise_k:
        hi *= 2.0
        if hi > _MAX_SCALE:
            return _MAX_SCALE
    lo = 0.0 if hi == 1.0 else hi / 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if cycle_peak_rise_k(p, duty.scaled(mid)) < trip_rise_k:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-6 * hi:
            break
    return lo


def _first_crossing(p: MotorParameters, a: FloatArray, c: FloatArray, big_e: FloatArray,
                    star: FloatArray, delta: float, amp: float, cum_t: FloatArray,
                    threshold: float) -> float:  # fmt: skip
    """The time the rise first reaches ``threshold`` (steady cycle ``star`` at the
    boundaries, transient ``amp**n * E_k * delta``)."""
    period = float(cum_t[-1])
    best_n, best_k = math.inf, -1
    for k in range(1, star.size):
        q = big_e[k] * delta
        s = star[k]
        if q >= 0.0:  # from above the steady cycle: falling towards it
            n = 0.0 if s + q >= threshold else math.inf
        elif s <= threshold:
            n = math.inf  # rising towards a steady cycle that stays below
        else:
            r = (threshold - s) / q
            n = 0.0 if r >= 1.0 or amp == 0.0 else max(0.0, math.ceil(math.log(r) / math.log(amp)))
            while n < math.inf and s + amp**n * q < threshold:  # rounding
                n += 1.0
        if n < best_n or (n == best_n and k < best_k):
            best_n, best_k = n, k
    if best_k < 0 or best_n == math.inf:
        return math.inf
    k = best_k - 1  # the crossing lies in segment k, from boundary k to k + 1
    theta_start = star[k] + amp**best_n * big_e[k] * delta
    t_in = _time_to_reach(p, float(a[k]), float(c[k]), float(theta_start), threshold)
    return best_n * period + float(cum_t[k]) + min(t_in, float(cum_t[k + 1] - cum_t[k]))


def _runaway_crossing(big_e: FloatArray, big_f: FloatArray, theta0: float, cum_t: FloatArray,
                      threshold: float) -> float:  # fmt: skip
    """No steady state: the cycles one after another until the threshold (at a boundary:
    a bound from above on the time, exact to a segment)."""
    theta = theta0
    for n in range(_MAX_RUNAWAY_CYCLES):
        bounds = big_e * theta + big_f
        hit = np.flatnonzero(bounds >= threshold)
        if hit.size:
            return n * float(cum_t[-1]) + float(cum_t[hit[0]])
        theta = float(bounds[-1])
    return math.inf


def forecast(p: MotorParameters, duty: DutyProfile, theta0_k: float, warning_rise_k: float,
             trip_rise_k: float, horizon_s: float = 6 * 3600.0,
             max_points: int = 600) -> DutyForecast:  # fmt: skip
    """Repeat ``duty`` from the present rise ``theta0_k`` (K): its cyclic steady state, the
    time to the warning and trip rises, the duty's margin, and the projected rise over
    ``horizon_s`` (at most ``max_points`` points, none for 0; longer if the trip comes
    later, up to twice the horizon)."""
    if duty.dt_s.size == 0 or duty.period_s <= 0:
        raise ValueError("duty: no segments")
    if not math.isfinite(theta0_k):
        raise ValueError(f"theta0_k: {theta0_k} is not finite")
    a, c, e, b = _coefficients(p, duty)
    big_e, big_f = _boundaries(e, b)
    cum_t = np.concatenate(([0.0], np.cumsum(duty.dt_s)))
    amp = float(big_e[-1])
    runaway = amp >= 1.0 or not np.isfinite(big_f[-1])
    if runaway:
        peak = low = math.inf
        star = np.full(big_e.size, math.inf)
        delta = 0.0
    else:
        star = big_e * (big_f[-1] / (1.0 - amp)) + big_f
        peak, low = float(star.max()), float(star.min())
        delta = theta0_k - float(star[0])

    def time_to(threshold: float) -> float:
        if theta0_k >= threshold:
            return 0.0
        if runaway:
            return _runaway_crossing(big_e, big_f, theta0_k, cum_t, threshold)
        return _first_crossing(p, a, c, big_e, star, delta, amp, cum_t, threshold)

    to_warning, to_trip = time_to(warning_rise_k), time_to(trip_rise_k)
    scale = duty_scale_limit(p, duty, trip_rise_k)
    if max_points <= 0:  # the figures only, no projection
        none = np.empty(0)
        return DutyForecast(duty.period_s, peak, low, to_warning, to_trip, scale, none, none)
    horizon = horizon_s if not math.isfinite(to_trip) else min(max(horizon_s, 1.2 * to_trip),
                                                               2 * horizon_s)  # fmt: skip
    cycles = max(1, math.ceil(horizon / duty.period_s))
    n = np.arange(cycles, dtype=np.float64)
    t = (n[:, None] * duty.period_s + cum_t[None, :-1]).ravel()
    if runaway:
        rows = []
        theta = theta0_k
        for _ in range(cycles):
            bounds = big_e * theta + big_f
            rows.append(bounds[:-1])
            theta = float(bounds[-1])
            if not math.isfinite(theta) or theta > 10 * max(trip_rise_k, 1.0):
                break
        rise = np.concatenate(rows)
        t = t[: rise.size]
    else:
        rise = (star[None, :-1] + (amp**n)[:, None] * big_e[None, :-1] * delta).ravel()
    keep = t <= horizon
    t, rise = t[keep], rise[keep]
    if t.size > max_points:  # thinned to max_points stretches, the highest point of each
        q, r = divmod(t.size, max_points)  # r stretches of q + 1 points, then of q
        k = np.arange(max_points)
        starts = k * q + np.minimum(k, r)
        highest = np.repeat(np.maximum.reduceat(rise, starts), np.diff(starts, append=t.size))
        hits = np.flatnonzero(rise == highest)
        idx = hits[np.searchsorted(hits, starts)]  # the first highest point of each stretch
        idx[0] = 0  # the projection starts at the present rise
        t, rise = t[idx], rise[idx]
    return DutyForecast(duty.period_s, peak, low, to_warning, to_trip, scale, t, rise)
