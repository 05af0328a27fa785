"""An external plant for the accuracy study: the paper's motor simulated by gym-electric-motor.

The plant
---------
GEM's (gym-electric-motor 3.0.3) permanent-magnet DC motor ``DcPermanentlyExcitedMotor``
on GEM's ideal 240 V supply, GEM's four-quadrant converter and GEM's ``PolynomialStaticLoad``,
integrated by GEM's explicit Euler solver at GEM's step ``tau = 1e-4 s`` (10 kHz), assembled
by ``gem.make("Finite-SC-PermExDc-v0" | "Cont-SC-PermExDc-v0", ...)``:

- motor: armature resistance 3.43 ohm, inductance 0.034 H, EMF/torque constant
  ``psi_e = 0.9348 V*s/rad`` (= N*m/A), total inertia 0.387 kg*m^2 (rotor 0.386 + load
  0.001: GEM's load divides by its own inertia, which must not be 0);
- load: viscous ``b = 0.0842 N*m*s/rad`` (the paper's full-load generator folded into
  friction) plus, with ``load_steps``, Coulomb steps of 1-4 N*m (GEM's static load
  ``sign(w) a + b w``, with ``a`` following ``COULOMB_LOAD_NM`` in GEM's own time; GEM
  smooths ``a`` linearly through +-a*1e-3/J rad/s around standstill);
- converter: ``"switching"`` is GEM's ``FiniteFourQuadrantConverter`` (one of +240, 0, -240 V
  for each whole 100 us step; GEM's interlocking time left at its default 0, so no dead
  time), ``"averaged"`` is GEM's ``ContFourQuadrantConverter`` (duty in [-1, 1] times 240 V
  for each step);
- limits: 200 rad/s, 25 A, 23.37 N*m, 240 V, so that nothing the schedule does reaches them
  (GEM's defaults are another motor's: 400 rad/s, 210 A, 38 N*m, 60 V). Every step is
  checked against GEM's termination rule on every state (its ``LimitConstraint``:
  ``|state / limit| > 1``), and a violation, which would end GEM's episode, raises
  ``GemLimitViolation``: a run is never cut short.

The drive's control is this module's own, not GEM's: an outer speed PI at 1 kHz (on the true
speed, as a drive's tacho gives it) with its output clamped to +-15 A, an inner current PI at
10 kHz with EMF feed-forward, its output clamped to +-240 V, both with conditional-integration
anti-windup; the speed reference is slew-limited to 20 rad/s^2. The averaged converter gets
the voltage reference as duty ``u / 240 V``; the switching one gets, each step, the state of
a first-order sigma-delta modulator: the state whose output (``+U`` action 1, ``0`` action 0,
``-U`` action 2; action 3 is also 0 V) lies nearest to the reference plus the accumulated
reference-minus-applied error. That error stays within +-U/2 (V per step), so over any N
steps the applied voltage's mean is within U/N of the reference's: 24 V over a millisecond,
0.024 V over a second.

The sample contract (the README's: interval means stamped at the interval's end)
---------------------------------------------------------------------------------
One sample per 10 GEM steps (1 ms), stamped at the end of its millisecond:
``t_s = 0.001, 0.002, ...`` s from rest at ``t = 0``;

- ``va_v``: the mean over the millisecond of the voltage GEM's converter applied to the
  armature in each of its 10 steps (GEM's state ``u``, denormalised: for ``"switching"`` the
  switched +-240/0 V, not the reference), V;
- ``ia_a``: the mean over the millisecond of the armature current, A: the trapezoid of the
  11 step-boundary currents, which is the exact mean of GEM's Euler trajectory (a straight
  line through each step);
- both with a front end's Gaussian noise (0.5 V, 0.05 A standard deviation, from ``seed``)
  and quantised by a 12-bit converter over +-400 V and +-25 A: ``code = round(x / lsb)``
  clipped to -2048..2047, times ``lsb`` (800/4096 V, 50/4096 A);
- truth: ``omega_rad_s``, GEM's speed at each stamp, rad/s, and ``theta_k``, the armature's
  temperature rise, K: 0 throughout (GEM's motor has no thermal model; its resistance is
  constant).

GEM returns states normalised by its ``limits`` (``state / limit``); they are multiplied
back here. The schedule is a fixed table (``SPEED_REFERENCE_RAD_S``, ``COULOMB_LOAD_NM``);
a run shorter than 250 s is the same schedule cut short.

GEM steps in Python: through ``env.step`` about 85 us per step on this project's machine, so
a 250 s run (2.5 M steps) would take 3.5 minutes. ``simulate`` therefore steps GEM's physical
system (``physical_system.simulate``: GEM's supply, converter, motor, load and solver) itself,
which skips only the environment's reference generator, reward and callbacks, none of which
touch the physics: 50-60 us per step, a 250 s run in 2.1 (averaged) to 2.5 (switching)
minutes. ``stepping="env"`` goes through ``env.step`` instead (the tests check that both give
the same numbers bit for bit). ``gem_run`` caches a run on disk.
"""

from __future__ import annotations

import math
import os
import tempfile
import zipfile
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from benchmarks.external.gem_env import (  # noqa: F401  (the schedule, re-exported)
    _ENV_IDS,
    COULOMB_LOAD_NM,
    DEFAULT_DURATION_S,
    J_TOTAL_KG_M2,
    LA_H,
    PSI_E_VS_PER_RAD,
    RA_OHM,
    SAMPLE_PERIOD_S,
    SPEED_REFERENCE_RAD_S,
    STEPS_PER_SAMPLE,
    SUPPLY_V,
    TAU_S,
    Converter,
    make_env,
)

#: Bump on any change that changes a run (plant, control, schedule, sampling); part of the
#: cache's file names.
PLANT_VERSION = 1

# The drive's own control.
CONTROL_CURRENT_LIMIT_A = 15.0
REFERENCE_SLEW_RAD_S2 = 20.0
_CURRENT_BANDWIDTH_RAD_S = 600.0  # current PI: zero on the armature pole, crossover here
_KP_I_V_PER_A = LA_H * _CURRENT_BANDWIDTH_RAD_S
_KI_I_V_PER_AS = RA_OHM * _CURRENT_BANDWIDTH_RAD_S
_SPEED_BANDWIDTH_RAD_S = 20.0  # speed PI: crossover here, integral time 4 / crossover
_KP_W_AS_PER_RAD = J_TOTAL_KG_M2 * _SPEED_BANDWIDTH_RAD_S / PSI_E_VS_PER_RAD
_KI_W_A_PER_RAD = _KP_W_AS_PER_RAD * _SPEED_BANDWIDTH_RAD_S / 4.0

# The front end.
VA_NOISE_V = 0.5
IA_NOISE_A = 0.05
VA_LSB_V = 800.0 / 4096.0  # 12 bits over +-400 V
IA_LSB_A = 50.0 / 4096.0  # 12 bits over +-25 A
_CODE_MIN, _CODE_MAX = -2048, 2047

# GEM's FiniteFourQuadrantConverter: action -> (leg A, leg B) = ([1,1,2,2], [1,2,1,2]), a
# 2QC leg giving 1 (upper switch on) or 0 (lower on), output leg A - leg B, times the supply.
# (numpy integers: gymnasium's Discrete.contains, which GEM asserts on, checks them faster.)
_ACTION_PLUS = np.int64(1)  # +U
_ACTION_ZERO = np.int64(0)  # 0 V (both legs up; action 3, both down, is 0 V as well)
_ACTION_MINUS = np.int64(2)  # -U

Stepping = Literal["physical_system", "env"]


class GemLimitViolation(RuntimeError):
    """GEM's limit check failed: a state left its limit, so GEM would end the episode."""


@dataclass(frozen=True, eq=False)
class GemRun:
    """One GEM run as a gateway would send it, with its truth (see the module docstring).

    Arrays are float64 of shape (N,), N = duration_s * 1000. Compare runs array by array.
    """

    t_s: NDArray[np.float64]  # sample stamps, s: the end of each millisecond
    va_v: NDArray[np.float64]  # interval-mean armature voltage, noisy and quantised, V
    ia_a: NDArray[np.float64]  # interval-mean armature current, noisy and quantised, A
    omega_rad_s: NDArray[np.float64]  # true speed at each stamp, rad/s
    converter: Converter  # "switching" (Finite-4QC) or "averaged" (Cont-4QC)
    load_steps: bool  # whether the Coulomb load steps were applied
    seed: int  # seed of the front end's noise
    duration_s: float  # simulated time, s

    @property
    def theta_k(self) -> NDArray[np.float64]:
        """True armature temperature rise at each stamp, K: zero (GEM's winding temperature
        is constant)."""
        return np.zeros_like(self.t_s)


def _n_samples(duration_s: float) -> int:
    n = round(duration_s / SAMPLE_PERIOD_S)
    if not (math.isfinite(duration_s) and n >= 1 and abs(n * SAMPLE_PERIOD_S - duration_s) < 1e-9):
        raise ValueError(f"duration_s: {duration_s} s is not a positive whole number of ms")
    return n


def _check_converter(converter: str) -> None:
    if converter not in _ENV_IDS:
        raise ValueError(f"converter: {converter!r} is neither 'switching' nor 'averaged'")


def _pi(e: float, integ: float, kp: float, ki_dt: float, ff: float, limit: float
        ) -> tuple[float, float]:  # fmt: skip
    """A PI step with feed-forward ``ff`` and output limit ``+-limit``; conditional
    integration (the integral moves on unless the output is at a limit and the error
    pushes further into it). Returns the output and the new integral."""
    cand = integ + ki_dt * e
    out = kp * e + cand + ff
    if out > limit:
        return limit, cand if e < 0.0 else integ
    if out < -limit:
        return -limit, cand if e > 0.0 else integ
    return out, cand


def _simulate_clean(
    converter: Converter, load_steps: bool, n_samples: int, stepping: Stepping
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Noise-free interval means (va V, ia A) and the speed at each stamp (rad/s)."""
    env = make_env(converter, load_steps)
    uenv = env.unwrapped
    psys = uenv.physical_system
    pos = psys.state_positions
    lim = psys.limits
    wi, ii, ui = pos["omega"], pos["i"], pos["u"]
    w_lim, i_lim, u_lim = float(lim[wi]), float(lim[ii]), float(lim[ui])
    names = list(psys.state_names)

    env.reset(seed=0)  # GEM draws nothing here (constant initial state); fixed for all that

    def violation(state: NDArray[np.float64], k: int) -> GemLimitViolation:
        values = ", ".join(f"{n}={v * m:.4g}" for n, v, m in zip(names, state, lim, strict=True))
        return GemLimitViolation(f"GEM's limits exceeded at t={(k + 1) * TAU_S:.4f} s: {values}")

    simulate = psys.simulate
    env_step = env.step
    by_env = stepping == "env"
    switching = converter == "switching"

    va = np.empty(n_samples)
    ia = np.empty(n_samples)
    om = np.empty(n_samples)
    ref_t = [t for t, _ in SPEED_REFERENCE_RAD_S]
    ref_w = [w for _, w in SPEED_REFERENCE_RAD_S]
    slew = REFERENCE_SLEW_RAD_S2 * SAMPLE_PERIOD_S
    kp_w, ki_w_dt = _KP_W_AS_PER_RAD, _KI_W_A_PER_RAD * SAMPLE_PERIOD_S
    kp_i, ki_i_dt = _KP_I_V_PER_A, _KI_I_V_PER_AS * TAU_S
    i_max, u_max, half_u = CONTROL_CURRENT_LIMIT_A, SUPPLY_V, 0.5 * SUPPLY_V
    ke = PSI_E_VS_PER_RAD

    w = i = 0.0  # GEM's initial state: at rest, no current
    w_ref = integ_w = integ_i = sd_error = 0.0
    k = 0
    for j in range(n_samples):
        # Speed loop, at the start of the millisecond.
        target = ref_w[bisect_right(ref_t, j * SAMPLE_PERIOD_S) - 1]
        w_ref += min(max(target - w_ref, -slew), slew)
        i_ref, integ_w = _pi(w_ref - w, integ_w, kp_w, ki_w_dt, 0.0, i_max)

        sum_u = sum_i = 0.0
        for _ in range(STEPS_PER_SAMPLE):
            # Current loop, each step.
            u_ref, integ_i = _pi(i_ref - i, integ_i, kp_i, ki_i_dt, ke * w, u_max)
            action: Any
            if switching:  # sigma-delta: the state nearest to what is owed
                owed = sd_error + u_ref
                if owed >= half_u:
                    action = _ACTION_PLUS
                elif owed <= -half_u:
                    action = _ACTION_MINUS
                else:
                    action = _ACTION_ZERO
            else:
                action = np.array([u_ref / u_max])
            if by_env:
                (state, _), _, terminated, truncated, _ = env_step(action)
                if terminated or truncated:  # GEM's constraint monitor ended the episode
                    raise violation(state, k)
            else:
                state = simulate(action)
            s = state.tolist()
            if max(map(abs, s)) > 1.0:  # GEM's LimitConstraint on all states, inline
                raise violation(state, k)
            w = s[wi] * w_lim
            i_new = s[ii] * i_lim
            u = s[ui] * u_lim  # the voltage GEM applied through this step
            if switching:
                sd_error += u_ref - u
            sum_u += u
            sum_i += 0.5 * (i + i_new)
            i = i_new
            k += 1
        va[j] = sum_u / STEPS_PER_SAMPLE
        ia[j] = sum_i / STEPS_PER_SAMPLE
        om[j] = w
    env.close()
    return va, ia, om


def _adc(x: NDArray[np.float64], lsb: float) -> NDArray[np.float64]:
    """12-bit quantisation: ``round(x / lsb)`` clipped to -2048..2047, times ``lsb``."""
    code = np.clip(np.round(x / lsb), _CODE_MIN, _CODE_MAX)
    return np.asarray(code * lsb, dtype=np.float64)


def _run(
    converter: Converter,
    load_steps: bool,
    seed: int,
    va_clean: NDArray[np.float64],
    ia_clean: NDArray[np.float64],
    omega: NDArray[np.float64],
) -> GemRun:
    """The front end (noise from ``seed``, then the ADC) on noise-free interval means."""
    n = va_clean.size
    rng = np.random.default_rng(seed)
    va_noise = rng.normal(0.0, VA_NOISE_V, n)
    ia_noise = rng.normal(0.0, IA_NOISE_A, n)
    return GemRun(
        t_s=np.arange(1, n + 1, dtype=np.float64) * SAMPLE_PERIOD_S,
        va_v=_adc(va_clean + va_noise, VA_LSB_V),
        ia_a=_adc(ia_clean + ia_noise, IA_LSB_A),
        omega_rad_s=np.asarray(omega, dtype=np.float64),
        converter=converter,
        load_steps=load_steps,
        seed=seed,
        duration_s=n * SAMPLE_PERIOD_S,
    )


def simulate(
    converter: Converter,
    load_steps: bool,
    duration_s: float = DEFAULT_DURATION_S,
    seed: int = 1,
    *,
    stepping: Stepping = "physical_system",
) -> GemRun:
    """Run GEM for ``duration_s`` (s, a whole number of ms) of the schedule from rest.

    ``converter`` is ``"switching"`` (GEM's Finite-4QC) or ``"averaged"`` (Cont-4QC);
    ``load_steps`` adds the Coulomb load steps; ``seed`` seeds the front end's noise only
    (GEM's simulation is deterministic). ``stepping="env"`` steps GEM's environment
    (``env.step``) instead of its physical system: the same numbers, slower. Raises
    ``GemLimitViolation`` if GEM's limits are ever exceeded. About 55 us per 0.1 ms step
    (``"env"``: 85 us), so 2.1-2.5 minutes for the full 250 s.
    """
    _check_converter(converter)
    if stepping not in ("physical_system", "env"):
        raise ValueError(f"stepping: {stepping!r} is neither 'physical_system' nor 'env'")
    n = _n_samples(duration_s)
    return _run(converter, load_steps, seed, *_simulate_clean(converter, load_steps, n, stepping))


def cache_path(cache_dir: Path, converter: Converter, load_steps: bool, duration_s: float) -> Path:
    """The ``.npz`` file under ``cache_dir`` that holds a run's noise-free samples."""
    _check_converter(converter)
    load = "load-steps" if load_steps else "no-load-steps"
    n = _n_samples(duration_s)
    return cache_dir / f"gem_plant_v{PLANT_VERSION}_{converter}_{load}_{n}ms.npz"


def gem_run(
    converter: Converter,
    load_steps: bool,
    duration_s: float = DEFAULT_DURATION_S,
    seed: int = 1,
    cache_dir: Path | None = None,
) -> GemRun:
    """``simulate(converter, load_steps, duration_s, seed)``, cached under ``cache_dir``.

    The cache holds GEM's noise-free interval means and speeds (the simulation does not depend
    on ``seed``), one file per converter, load steps, duration and ``PLANT_VERSION``; the
    noise of ``seed`` is added on loading, so every seed is instant once the simulation is
    stored, and equal to ``simulate``'s. ``cache_dir`` must be a git-ignored directory (e.g.
    ``out/external/``); it is created if missing. An unreadable or mismatching file is
    simulated again and replaced.
    """
    if cache_dir is None:
        return simulate(converter, load_steps, duration_s, seed)
    path = cache_path(cache_dir, converter, load_steps, duration_s)
    n = _n_samples(duration_s)
    try:
        # Opened here: np.load leaks the file it opened if it is a damaged zip.
        with open(path, "rb") as f, np.load(f) as z:
            ok = (
                int(z["plant_version"]) == PLANT_VERSION
                and str(z["converter"]) == converter
                and bool(z["load_steps"]) == load_steps
                and z["va_clean_v"].shape == (n,)
            )
            if ok:
                clean = (z["va_clean_v"], z["ia_clean_a"], z["omega_rad_s"])
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile):  # absent or damaged
        ok = False
    if not ok:
        clean = _simulate_clean(converter, load_steps, n, "physical_system")
        cache_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=path.stem + ".", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(
                    f,
                    plant_version=PLANT_VERSION,
                    converter=converter,
                    load_steps=load_steps,
                    va_clean_v=clean[0],
                    ia_clean_a=clean[1],
                    omega_rad_s=clean[2],
                )
            os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the cache from other users
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return _run(converter, load_steps, seed, *clean)
