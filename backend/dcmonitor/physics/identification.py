"""Identification of the thermal parameters from test data (model.md §8, paper §6.1).

Each steady-state test at current ``i`` (A), speed ``w`` (rad/s) and rise
``theta`` (K) balances losses against heat flow::

    i^2*Ra0*(1 + alpha*theta) = k0*theta + (k0*kT)*|w|*theta - k_ir*w^2

which is linear in ``(k0, m = k0*kT, k_ir)`` and is solved by least squares
over all tests. With the paper's three tests (locked rotor, no load, full
load) the system is square and the solution is the paper's sequential one.
The heating curve of the full-load test gives the time constant ``tau``
(s) of ``theta(t) = theta_inf + (theta(0) - theta_inf)*exp(-t/tau)`` and
``H = tau*c`` (J/K) with ``c = k0*(1 + kT*|w|) - i^2*Ra0*alpha`` (W/K).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from dcmonitor.physics.checks import finite as _finite
from dcmonitor.physics.checks import positive as _positive
from dcmonitor.physics.parameters import MotorParameters

_MIN_TESTS = 3
_MIN_CURVE_POINTS = 3
_RANK_RTOL = 1e-10
_MISSING_TESTS = "need a locked-rotor test and two tests at different speeds"


@dataclass(frozen=True)
class SteadyStateTest:
    """One steady-state test: current (A), speed (rad/s, 0 for locked rotor), rise (K)."""

    current_a: float
    speed_rad_s: float
    rise_k: float

    def __post_init__(self) -> None:
        _finite("current_a", self.current_a)
        _finite("speed_rad_s", self.speed_rad_s)
        _finite("rise_k", self.rise_k)


@dataclass(frozen=True)
class ThermalIdentification:
    """Identified thermal parameters (units as in :class:`MotorParameters`)."""

    k0: float
    kT: float
    k_ir: float
    H: float
    time_constant_s: float

    def apply_to(self, p: MotorParameters) -> MotorParameters:
        """Return ``p`` with ``k0, kT, k_ir, H`` replaced, validated against the field bounds."""
        update = {"k0": self.k0, "kT": self.kT, "k_ir": self.k_ir, "H": self.H}
        # model_copy(update=...) skips validation; re-validate so that a bad fit cannot slip in.
        return MotorParameters.model_validate(p.model_copy(update=update).model_dump())


def rise_from_resistance_k(resistance_ohm: float, Ra0: float, alpha: float) -> float:
    """Winding rise from a resistance measurement, ``(R/Ra0 - 1)/alpha`` (K).

    Examples
    --------
    >>> round(rise_from_resistance_k(4.2, 3.43, 0.004), 2)
    56.12
    """
    r = _positive("resistance_ohm", resistance_ohm)
    return (r / _positive("Ra0", Ra0) - 1.0) / _positive("alpha", alpha)


def identify_heat_transfer(
    tests: Sequence[SteadyStateTest], Ra0: float, alpha: float
) -> tuple[float, float, float]:
    """Heat-transfer parameters from steady-state tests by linear least squares.

    Parameters
    ----------
    tests : sequence of SteadyStateTest
        At least 3 tests that determine all three unknowns, e.g. a locked-rotor
        test and two tests at different speeds.
    Ra0 : float
        Armature resistance at ambient, ohm.
    alpha : float
        Temperature coefficient of resistance, 1/K.

    Returns
    -------
    (k0, kT, k_ir) : tuple of float
        W/K, s/rad, W/(rad/s)^2.

    Examples
    --------
    >>> tests = [SteadyStateTest(8.2, 0.0, 69.0), SteadyStateTest(0.4, 96.3, 7.0),
    ...          SteadyStateTest(7.75, 86.0, 56.5)]
    >>> [round(v, 4) for v in identify_heat_transfer(tests, 3.43, 0.004)]
    [4.265, 0.0019, 0.0037]
    """
    ra0 = _positive("Ra0", Ra0)
    alpha_ = _finite("alpha", alpha)
    if len(tests) < _MIN_TESTS:
        raise ValueError(f"tests: {_MISSING_TESTS}, got {len(tests)} tests")
    current = np.array([t.current_a for t in tests], dtype=np.float64)
    speed = np.abs(np.array([t.speed_rad_s for t in tests], dtype=np.float64))
    rise = np.array([t.rise_k for t in tests], dtype=np.float64)
    design = np.column_stack([rise, speed * rise, -(speed**2)])
    losses = current**2 * ra0 * (1.0 + alpha_ * rise)
    # Rank of the column-scaled matrix: the columns differ in scale by orders of magnitude.
    norms = np.linalg.norm(design, axis=0)
    scaled = design / np.where(norms > 0.0, norms, 1.0)
    rank = int(np.linalg.matrix_rank(scaled, rtol=_RANK_RTOL))
    if rank < 3:
        speeds = ", ".join(f"{w:g}" for w in sorted(set(speed.tolist())))
        raise ValueError(f"tests: {_MISSING_TESTS} (rank {rank} of 3; speeds in rad/s: {speeds})")
    solution, *_ = np.linalg.lstsq(design, losses, rcond=None)
    k0, m, k_ir = (float(v) for v in solution)
    if k0 <= 0.0:
        raise ValueError(f"tests: identified k0 = {k0:.6g} W/K is not positive")
    return k0, m / k0, k_ir


def fit_time_constant_s(t_s: ArrayLike, rise_k: ArrayLike, final_rise_k: float) -> float:
    """Time constant of a heating curve approaching ``final_rise_k``.

    Fits ``ln(final - theta) = ln(final - theta(0)) - t/tau`` by least squares
    with weights ``(final - theta)^2`` (which undo the log's stretching of
    small differences); points with ``final - theta <= 0`` are ignored.

    Parameters
    ----------
    t_s : (n,) array_like
        Times, s.
    rise_k : (n,) array_like
        Rises at those times, K.
    final_rise_k : float
        Steady-state rise of the test, K.

    Returns
    -------
    float
        Time constant ``tau``, s.

    Examples
    --------
    >>> t = np.array([0.0, 600.0, 1800.0, 3600.0])
    >>> round(fit_time_constant_s(t, 50.0 * -np.expm1(-t / 3000.0), 50.0), 6)
    3000.0
    """
    t = np.asarray(t_s, dtype=np.float64)
    theta = np.asarray(rise_k, dtype=np.float64)
    final = _finite("final_rise_k", final_rise_k)
    if t.ndim != 1 or t.shape != theta.shape:
        raise ValueError("t_s, rise_k: must be 1-D arrays of equal length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(theta))):
        raise ValueError("t_s, rise_k: must be finite")
    gap = final - theta
    usable = gap > 0.0
    n_usable = int(np.count_nonzero(usable))
    if n_usable < _MIN_CURVE_POINTS or np.ptp(t[usable]) == 0.0:
        raise ValueError(
            f"rise_k: need at least {_MIN_CURVE_POINTS} points below final_rise_k "
            f"at different times, got {n_usable}"
        )
    weight = gap[usable]  # sqrt of the weight (final - theta)^2
    design = np.column_stack([np.ones(n_usable), t[usable]]) * weight[:, None]
    (_, slope), *_ = np.linalg.lstsq(design, np.log(gap[usable]) * weight, rcond=None)
    if slope >= 0.0:
        raise ValueError("rise_k: the curve does not approach final_rise_k")
    return float(-1.0 / slope)


def thermal_capacity_j_per_k(
    tau_s: float,
    k0: float,
    kT: float,
    speed_rad_s: float,
    *,
    current_a: float = 0.0,
    Ra0: float = 0.0,
    alpha: float = 0.0,
) -> float:
    """Thermal capacity ``H = tau*(k0*(1 + kT*|w|) - i^2*Ra0*alpha)`` (J/K).

    With the defaults (no current) this is the paper's ``H = tau*k0*(1 + kT*w)``,
    exact for a cooling curve; pass the test current, ``Ra0`` and ``alpha`` for a
    heating curve, whose time constant the temperature-dependent copper loss
    lengthens.

    Examples
    --------
    >>> round(thermal_capacity_j_per_k(3360.0, 4.33, 0.0028, 86.0))
    18052
    """
    w = abs(_finite("speed_rad_s", speed_rad_s))
    c = k0 * (1.0 + kT * w) - _finite("current_a", current_a) ** 2 * Ra0 * alpha
    return _positive("tau_s", tau_s) * c


def identify_thermal_parameters(
    locked_rotor: SteadyStateTest,
    no_load: SteadyStateTest,
    full_load: SteadyStateTest,
    heating_t_s: ArrayLike,
    heating_rise_k: ArrayLike,
    Ra0: float,
    alpha: float,
    extra_tests: Sequence[SteadyStateTest] = (),
) -> ThermalIdentification:
    """The paper's identification procedure: steady-state tests, then the heating curve.

    Parameters
    ----------
    locked_rotor, no_load, full_load : SteadyStateTest
        The paper's three steady-state tests; ``full_load`` is the final state
        of the heating curve.
    heating_t_s, heating_rise_k : (n,) array_like
        Heating curve of the full-load test, s and K.
    Ra0 : float
        Armature resistance at ambient, ohm.
    alpha : float
        Temperature coefficient of resistance, 1/K.
    extra_tests : sequence of SteadyStateTest
        Further steady-state tests for the least-squares fit.

    Returns
    -------
    ThermalIdentification
    """
    tests = [locked_rotor, no_load, full_load, *extra_tests]
    k0, kT, k_ir = identify_heat_transfer(tests, Ra0, alpha)
    tau = fit_time_constant_s(heating_t_s, heating_rise_k, full_load.rise_k)
    H = thermal_capacity_j_per_k(
        tau, k0, kT, full_load.speed_rad_s, current_a=full_load.current_a, Ra0=Ra0, alpha=alpha
    )
    return ThermalIdentification(k0=k0, kT=kT, k_ir=k_ir, H=H, time_constant_s=tau)
