"""Thermal limits of the single-node armature model (model.md §7).

With a constant heating-equivalent (RMS) armature current ``I`` (A) and speed
``w`` (rad/s), the thermal equation of model.md §2 is linear in the rise
``theta`` (K above ambient)::

    H dtheta/dt = a - c*theta
    a(I, w)     = I^2*Ra0 + k_ir*w^2                      (W)
    c(I, w)     = k0*(1 + kT*|w|) - I^2*Ra0*alpha         (W/K; c <= 0 is thermal runaway)
    theta_inf   = a/c                                     (K, steady-state rise)
    theta(t)    = theta_inf + (theta0 - theta_inf)*exp(-c*t/H)

``|w|`` makes the fan term and the iron loss the same in reverse rotation.
Times are in seconds, currents in amperes, rises in kelvin. Functions return
``math.inf`` for "never" (a limit that is not reached, or a runaway steady
state) and never return NaN; invalid arguments raise ``ValueError`` naming
the argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numba import njit

from dcmonitor.physics.checks import finite as _finite
from dcmonitor.physics.checks import positive as _positive
from dcmonitor.physics.parameters import MotorParameters

_SHORT_HORIZONS_S = (60.0, 600.0)
_REL_TOL = 1e-12
_MAX_ITERATIONS = 400  # the bracket also shrinks by bisection when regula falsi stalls
_MAX_DOUBLINGS = 500  # 2**500 A: its square (the copper loss) is still a finite float
_EXP_OVERFLOW = 700.0  # math.expm1 raises OverflowError just above 709.78


@dataclass(frozen=True)
class ThermalLimits:
    """Thermal limits at one operating point (see :func:`thermal_limits`).

    Currents in A, time in s (``math.inf``: never), rise in K (``math.inf``: runaway).
    """

    continuous_current_a: float
    short_time_current_60s_a: float
    short_time_current_600s_a: float
    time_to_limit_s: float
    steady_state_rise_k: float


def _coefficients(p: MotorParameters, current_a: float, speed_rad_s: float) -> tuple[float, float]:
    """Return ``(a, c)`` of ``H dtheta/dt = a - c*theta`` (W, W/K)."""
    i2 = _finite("current_a", current_a) ** 2
    w = abs(_finite("speed_rad_s", speed_rad_s))
    a = i2 * p.Ra0 + p.k_ir * w * w
    c = p.k0 * (1.0 + p.kT * w) - i2 * p.Ra0 * p.alpha
    return a, c


def _rise(p: MotorParameters, a: float, c: float, theta0: float, t: float) -> float:
    # theta(t) = theta0 + (a - c*theta0) * (t/H) * expm1(x)/x with x = -c*t/H: one formula,
    # accurate for c > 0, c < 0 (runaway) and c -> 0 (where it tends to theta0 + a*t/H).
    g = a - c * theta0
    x = -c * t / p.H
    if x > _EXP_OVERFLOW:
        return theta0 if g == 0.0 else math.copysign(math.inf, g)
    phi = 1.0 if x == 0.0 else math.expm1(x) / x
    return theta0 + g * (t / p.H) * phi


def _time_to_reach(p: MotorParameters, a: float, c: float, theta0: float, target: float) -> float:
    # theta(t) is monotone, so the first crossing solves target = theta(t) exactly:
    # t = -(H/c) * ln(1 - c*d/g) with d = target - theta0 and g = a - c*theta0 = H*theta'(0).
    d = target - theta0
    if d == 0.0:
        return 0.0
    g = a - c * theta0
    if g == 0.0 or (g > 0.0) != (d > 0.0):
        return math.inf  # at rest, or moving away from the target
    if c == 0.0:
        return p.H * d / g
    y = c * d / g
    if y >= 1.0:
        return math.inf  # the target lies at or beyond the steady state
    return -(p.H / c) * math.log1p(-y)


def steady_state_rise_k(p: MotorParameters, current_a: float, speed_rad_s: float) -> float:
    """Steady-state rise ``theta_inf = a/c`` at constant current and speed.

    Parameters
    ----------
    p : MotorParameters
    current_a, speed_rad_s : float
        Heating-equivalent (RMS) armature current, A; speed, rad/s (sign ignored).

    Returns
    -------
    float
        Rise above ambient, K; ``math.inf`` if ``c <= 0`` (thermal runaway).

    Examples
    --------
    >>> round(steady_state_rise_k(MotorParameters(), 7.75, 86.0), 1)
    52.0
    """
    a, c = _coefficients(p, current_a, speed_rad_s)
    return a / c if c > 0.0 else math.inf


def rise_after_k(
    p: MotorParameters, current_a: float, speed_rad_s: float, theta0_k: float, duration_s: float
) -> float:
    """Rise after ``duration_s`` at constant current and speed, from ``theta0_k``.

    Valid for ``c > 0`` (approach to ``theta_inf``), ``c < 0`` (exponential
    runaway; may return ``math.inf``) and ``c == 0`` (``theta0 + a*t/H``).

    Parameters
    ----------
    p : MotorParameters
    current_a, speed_rad_s : float
        Heating-equivalent (RMS) armature current, A; speed, rad/s (sign ignored).
    theta0_k : float
        Initial rise, K.
    duration_s : float
        Elapsed time, s (>= 0).

    Returns
    -------
    float
        Rise, K.

    Examples
    --------
    >>> round(rise_after_k(MotorParameters(), 0.0, 0.0, 50.0, 18000.0 / 4.33), 3)
    18.394
    """
    a, c = _coefficients(p, current_a, speed_rad_s)
    theta0 = _finite("theta0_k", theta0_k)
    if _finite("duration_s", duration_s) < 0.0:
        raise ValueError("duration_s: must be >= 0")
    return _rise(p, a, c, theta0, duration_s)


def continuous_current_limit_a(p: MotorParameters, speed_rad_s: float, theta_max_k: float) -> float:
    """Largest constant current whose steady-state rise is ``theta_max_k``.

    ``I_cont = sqrt((k0*(1 + kT*|w|)*theta_max - k_ir*w^2) / (Ra0*(1 + alpha*theta_max)))``.

    Parameters
    ----------
    p : MotorParameters
    speed_rad_s : float
        Speed, rad/s (sign ignored).
    theta_max_k : float
        Permitted rise, K (> 0).

    Returns
    -------
    float
        Current, A; 0.0 if the iron loss alone reaches ``theta_max_k``.

    Examples
    --------
    >>> round(continuous_current_limit_a(MotorParameters(), 86.0, 105.0), 2)
    10.47
    """
    w = abs(_finite("speed_rad_s", speed_rad_s))
    theta_max = _positive("theta_max_k", theta_max_k)
    numerator = p.k0 * (1.0 + p.kT * w) * theta_max - p.k_ir * w * w
    if numerator <= 0.0:
        return 0.0
    return math.sqrt(numerator / (p.Ra0 * (1.0 + p.alpha * theta_max)))


def short_time_current_limit_a(
    p: MotorParameters, speed_rad_s: float, theta0_k: float, theta_max_k: float, horizon_s: float
) -> float:
    """Largest constant current that keeps the rise at ``horizon_s`` within ``theta_max_k``.

    ``theta(horizon)`` increases with the current, so the limit is found in a bracket
    (doubling) by Illinois regula falsi to a relative width of 1e-12.

    Parameters
    ----------
    p : MotorParameters
    speed_rad_s : float
        Speed, rad/s (sign ignored).
    theta0_k, theta_max_k : float
        Present and permitted (> 0) rise, K.
    horizon_s : float
        Horizon, s (> 0).

    Returns
    -------
    float
        Current, A; 0.0 if even zero current ends above ``theta_max_k``.

    Examples
    --------
    >>> round(short_time_current_limit_a(MotorParameters(), 86.0, 50.0, 105.0, 600.0), 1)
    21.3
    """
    _finite("speed_rad_s", speed_rad_s)
    theta0 = _finite("theta0_k", theta0_k)
    theta_max = _positive("theta_max_k", theta_max_k)
    horizon = _positive("horizon_s", horizon_s)

    return float(_short_time_limit(p.Ra0, p.alpha, p.k0, p.kT, p.k_ir, p.H,
                                   abs(speed_rad_s), theta0, theta_max, horizon))  # fmt: skip


@njit(cache=True, error_model="numpy")
def _end_rise(ra0: float, alpha: float, k0: float, kT: float, k_ir: float, H: float, w: float,
              theta0: float, horizon: float, current: float) -> float:  # fmt: skip
    """:func:`_rise` after ``horizon`` s at ``current`` A (``_coefficients`` inlined)."""
    i2 = current * current
    a = i2 * ra0 + k_ir * w * w
    c = k0 * (1.0 + kT * w) - i2 * ra0 * alpha
    g = a - c * theta0
    x = -c * horizon / H
    if x > _EXP_OVERFLOW:
        return theta0 if g == 0.0 else math.copysign(math.inf, g)
    phi = 1.0 if x == 0.0 else math.expm1(x) / x
    return theta0 + g * (horizon / H) * phi


@njit(cache=True, error_model="numpy")
def _short_time_limit(ra0: float, alpha: float, k0: float, kT: float, k_ir: float, H: float,
                      w: float, theta0: float, theta_max: float, horizon: float
                      ) -> float:  # fmt: skip
    """The root finding of :func:`short_time_current_limit_a`, compiled (it runs with every
    estimate): ``w`` is the speed's magnitude, rad/s."""
    args = (ra0, alpha, k0, kT, k_ir, H, w, theta0, horizon)
    if _end_rise(*args, 0.0) > theta_max:
        return 0.0
    lo, hi = 0.0, 1.0
    for _ in range(_MAX_DOUBLINGS):
        if _end_rise(*args, hi) > theta_max:
            break
        lo, hi = hi, 2.0 * hi
    # Illinois regula falsi on the bracket: superlinear (about 10 evaluations instead of
    # bisection's 40), and ``lo`` stays on the safe side of the limit throughout.
    f_lo, f_hi = _end_rise(*args, lo) - theta_max, _end_rise(*args, hi) - theta_max
    side = 0
    for _ in range(_MAX_ITERATIONS):
        if hi - lo <= _REL_TOL * hi:
            break
        mid = math.nan
        if math.isfinite(f_hi) and f_hi != f_lo:
            mid = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not lo < mid < hi:  # also NaN: bisect
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break  # float resolution reached
        f_mid = _end_rise(*args, mid) - theta_max
        if f_mid > 0.0:
            hi, f_hi = mid, f_mid
            if side == 1:
                f_lo *= 0.5
            side = 1
        else:
            lo, f_lo = mid, f_mid
            if side == -1:
                f_hi *= 0.5
            side = -1
    return lo


def time_to_limit_s(
    p: MotorParameters, current_a: float, speed_rad_s: float, theta0_k: float, theta_max_k: float
) -> float:
    """Time until the rise reaches ``theta_max_k`` at constant current and speed.

    ``t = -(H/c)*ln((theta_max - theta_inf)/(theta0 - theta_inf))`` for ``c != 0``
    (also in runaway, ``c < 0``) and ``t = (theta_max - theta0)*H/a`` for ``c == 0``.

    Parameters
    ----------
    p : MotorParameters
    current_a, speed_rad_s : float
        Heating-equivalent (RMS) armature current, A; speed, rad/s (sign ignored).
    theta0_k, theta_max_k : float
        Present and permitted (> 0) rise, K.

    Returns
    -------
    float
        Time, s; 0.0 if already at or above the limit, ``math.inf`` if never reached.

    Examples
    --------
    >>> round(time_to_limit_s(MotorParameters(), 12.0, 86.0, 50.0, 105.0))
    3969
    """
    a, c = _coefficients(p, current_a, speed_rad_s)
    theta0 = _finite("theta0_k", theta0_k)
    theta_max = _positive("theta_max_k", theta_max_k)
    if theta0 >= theta_max:
        return 0.0
    return _time_to_reach(p, a, c, theta0, theta_max)


def cooling_time_s(
    p: MotorParameters, theta0_k: float, threshold_k: float, speed_rad_s: float = 0.0
) -> float:
    """Time for the rise to fall to ``threshold_k`` with zero current.

    Parameters
    ----------
    p : MotorParameters
    theta0_k, threshold_k : float
        Present rise and restart threshold, K.
    speed_rad_s : float
        Speed while cooling, rad/s (0 when stopped; sign ignored).

    Returns
    -------
    float
        Time, s; 0.0 if already at or below the threshold, ``math.inf`` if the
        zero-current steady rise (iron loss at speed) is at or above it.

    Examples
    --------
    >>> round(cooling_time_s(MotorParameters(), 100.0, 40.0))
    3809
    """
    a, c = _coefficients(p, 0.0, speed_rad_s)
    theta0 = _finite("theta0_k", theta0_k)
    threshold = _finite("threshold_k", threshold_k)
    if theta0 <= threshold:
        return 0.0
    return _time_to_reach(p, a, c, theta0, threshold)


def thermal_time_constant_s(p: MotorParameters, current_a: float, speed_rad_s: float) -> float:
    """Thermal time constant ``H/c`` at constant current and speed.

    Returns
    -------
    float
        Time constant, s; ``math.inf`` if ``c <= 0`` (no stable steady state).

    Examples
    --------
    >>> round(thermal_time_constant_s(MotorParameters(), 0.0, 86.0) / 60.0)
    56
    """
    _, c = _coefficients(p, current_a, speed_rad_s)
    return p.H / c if c > 0.0 else math.inf


def thermal_limits(
    p: MotorParameters, current_a: float, speed_rad_s: float, theta0_k: float, theta_max_k: float
) -> ThermalLimits:
    """Bundle the limits at one operating point (short-time horizons 60 s and 600 s).

    Parameters are as in :func:`time_to_limit_s`; the continuous and short-time
    limits depend on the speed and the present rise only, not on ``current_a``.
    """
    short_60, short_600 = (
        short_time_current_limit_a(p, speed_rad_s, theta0_k, theta_max_k, _SHORT_HORIZONS_S[0]),
        short_time_current_limit_a(p, speed_rad_s, theta0_k, theta_max_k, _SHORT_HORIZONS_S[1]),
    )
    return ThermalLimits(
        continuous_current_a=continuous_current_limit_a(p, speed_rad_s, theta_max_k),
        short_time_current_60s_a=short_60,
        short_time_current_600s_a=short_600,
        time_to_limit_s=time_to_limit_s(p, current_a, speed_rad_s, theta0_k, theta_max_k),
        steady_state_rise_k=steady_state_rise_k(p, current_a, speed_rad_s),
    )
