"""One drive's estimator: validates samples, runs the kernel, keeps the state.

``DriveEstimator.process(t, va, ia)`` consumes a batch (time s, armature
voltage V, armature current A; interval means stamped at each interval's end
by default) and returns estimates per sample or at the end of each
``every_s`` interval. A batch is validated whole before any of it reaches the
filter: a bad batch raises :class:`InvalidSamplesError` and changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dcmonitor.estimation import kernel as kn
from dcmonitor.estimation.settings import INSTANTANEOUS_MIN_RATE_HZ, EstimatorSettings
from dcmonitor.physics import thermal
from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]
SNAPSHOT_VERSION = 1
_MODES = {"zoh": kn.ZOH, "trapezoid": kn.TRAPEZOID, "crank_nicolson": kn.CRANK_NICOLSON}


class InvalidSamplesError(ValueError):
    """A batch of samples was refused; the message names the field and index."""


def parameter_vector(p: MotorParameters) -> FloatArray:
    """Pack motor parameters in the kernel's order (``kernel.RA0`` ... ``kernel.BF``)."""
    return np.array([p.Ra0, p.La, p.ke, p.kt, p.alpha, p.k0, p.kT, p.k_ir, p.H, p.J, p.b])


@dataclass(frozen=True)
class Estimates:
    """Estimates at the recorded samples, as columns (all arrays of one length)."""

    t_s: FloatArray
    ia_hat_a: FloatArray
    omega_rad_s: FloatArray
    theta_k: FloatArray
    load_torque_nm: FloatArray
    var_ia_a2: FloatArray
    var_omega_rad2_s2: FloatArray
    var_theta_k2: FloatArray
    innovation_a: FloatArray
    innovation_rms_a: FloatArray
    ia_rms_a: FloatArray
    omega_mean_rad_s: FloatArray
    observable_fraction: FloatArray
    n_samples: NDArray[np.int64]
    n_untrusted: NDArray[np.int64]
    ambient_c: float

    @classmethod
    def from_kernel(cls, out: FloatArray, ambient_c: float) -> Estimates:
        return cls(
            t_s=out[:, kn.OUT_T].copy(),
            ia_hat_a=out[:, kn.OUT_IA].copy(),
            omega_rad_s=out[:, kn.OUT_OMEGA].copy(),
            theta_k=out[:, kn.OUT_THETA].copy(),
            load_torque_nm=out[:, kn.OUT_TL].copy(),
            var_ia_a2=out[:, kn.OUT_VAR].copy(),
            var_omega_rad2_s2=out[:, kn.OUT_VAR + 1].copy(),
            var_theta_k2=out[:, kn.OUT_VAR + 2].copy(),
            innovation_a=out[:, kn.OUT_INNOV].copy(),
            innovation_rms_a=out[:, kn.OUT_INNOV_RMS].copy(),
            ia_rms_a=out[:, kn.OUT_IA_RMS].copy(),
            omega_mean_rad_s=out[:, kn.OUT_OMEGA_MEAN].copy(),
            observable_fraction=out[:, kn.OUT_OBSERVABLE].copy(),
            n_samples=out[:, kn.OUT_COUNT].astype(np.int64),
            n_untrusted=out[:, kn.OUT_UNTRUSTED].astype(np.int64),
            ambient_c=ambient_c,
        )

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def temperature_c(self) -> FloatArray:
        """Absolute armature temperature, degC."""
        return self.ambient_c + self.theta_k

    @property
    def observable(self) -> NDArray[np.bool_]:
        """True where most samples of the interval had current (state observed, not predicted)."""
        return self.observable_fraction >= 0.5


@dataclass
class Counters:
    """Samples the estimator did not use as given, since it was created."""

    clipped: int = 0
    non_finite: int = 0
    numeric_resets: int = 0
    gaps: int = 0

    def add(self, c: NDArray[np.int64]) -> None:
        self.clipped += int(c[kn.CNT_CLIPPED])
        self.non_finite += int(c[kn.CNT_NONFINITE])
        self.numeric_resets += int(c[kn.CNT_RESETS])
        self.gaps += int(c[kn.CNT_GAPS])


def _as_samples(name: str, values: ArrayLike) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise InvalidSamplesError(f"{name}: expected a 1-D sequence, got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise InvalidSamplesError(f"{name}[{bad[0]}]: not a finite number ({float(arr[bad[0]])})")
    return np.ascontiguousarray(arr)


@dataclass
class DriveEstimator:
    """The EKF of one drive, with its state carried between batches.

    Parameters
    ----------
    motor : MotorParameters, ``Ra0`` at ``motor.reference_temperature_c``.
    settings : EstimatorSettings
    ambient_c : ambient temperature, degC (temperatures are rises above it).
    initial_rise_k : armature temperature rise at start, K (0: at ambient).
    initial_speed_rad_s : speed at start, rad/s (0: at rest).

    Examples
    --------
    >>> est = DriveEstimator(MotorParameters())
    >>> out = est.process([0.001, 0.002], [10.0, 10.0], [2.0, 2.0])
    >>> len(out)
    2
    """

    motor: MotorParameters = field(default_factory=MotorParameters)
    settings: EstimatorSettings = field(default_factory=EstimatorSettings)
    ambient_c: float = 20.0
    initial_rise_k: float = 0.0
    initial_speed_rad_s: float = 0.0
    counters: Counters = field(default_factory=Counters, init=False)

    def __post_init__(self) -> None:
        n = self.settings.states
        self._params = parameter_vector(self.motor.at_ambient(self.ambient_c))
        self._qc = np.array(self.settings.process_noise(), dtype=np.float64)
        self._p0 = np.array(self.settings.initial_variances(), dtype=np.float64)
        self._x = np.zeros(n)
        self._x[1] = self.initial_speed_rad_s
        self._x[2] = self.initial_rise_k
        self._P = np.diag(self._p0)
        self._carry = np.zeros(kn.N_CARRY)
        self._bucket = -math.inf  # index of the last `every_s` boundary passed
        self._last: Estimates | None = None

    # -- state -----------------------------------------------------------------
    @property
    def state(self) -> FloatArray:
        """Present state ``[ia (A), omega (rad/s), theta (K)(, TL (N*m))]`` (a copy)."""
        return self._x.copy()

    @property
    def covariance(self) -> FloatArray:
        """Present error covariance (a copy)."""
        return self._P.copy()

    @property
    def last_time_s(self) -> float | None:
        """Time stamp of the last sample processed, s (None before the first)."""
        return float(self._carry[kn.CARRY_T]) if self._carry[kn.CARRY_INIT] else None

    @property
    def last_estimates(self) -> Estimates | None:
        """The rows returned by the last call of :meth:`process` that returned any."""
        return self._last

    def set_ambient(self, ambient_c: float) -> None:
        """Change the ambient, degC, keeping the absolute winding temperature continuous."""
        if not math.isfinite(ambient_c):
            raise InvalidSamplesError("ambient_c: not a finite number")
        params = parameter_vector(self.motor.at_ambient(ambient_c))
        self._x[2] -= ambient_c - self.ambient_c
        self._params = params
        self.ambient_c = ambient_c

    def warnings(self, sample_interval_s: float) -> list[str]:
        """Human-readable warnings about this drive's sampling."""
        out = []
        rate = 1.0 / sample_interval_s
        if self.settings.sample_semantics == "instantaneous" and rate < INSTANTANEOUS_MIN_RATE_HZ:
            out.append(
                f"instantaneous samples at {rate:.0f} Hz alias the converter's firing edges; "
                f"use interval means or sample at >= {INSTANTANEOUS_MIN_RATE_HZ:.0f} Hz"
            )
        return out

    # -- processing --------------------------------------------------------------
    def _validate(
        self, t: ArrayLike, va: ArrayLike, ia: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        ts = _as_samples("t", t)
        vs = _as_samples("va", va)
        cs = _as_samples("ia", ia)
        if not (ts.shape == vs.shape == cs.shape):
            raise InvalidSamplesError(
                f"va, ia: lengths differ from t ({ts.size}, {vs.size}, {cs.size})"
            )
        steps = np.diff(ts)
        bad = np.flatnonzero(steps <= 0.0)
        if bad.size:
            k = int(bad[0]) + 1
            now, before = float(ts[k]), float(ts[k - 1])
            raise InvalidSamplesError(
                f"t[{k}]: time stamps must increase ({now!r} s after {before!r} s)"
            )
        last = self.last_time_s
        if ts.size and last is not None and ts[0] <= last:
            raise InvalidSamplesError(
                f"t[0]: {float(ts[0])!r} s is not after the last sample processed ({last!r} s)"
            )
        return ts, vs, cs

    def _record_indices(self, t: FloatArray, every_s: float | None) -> NDArray[np.int64]:
        if every_s is None:
            return np.arange(t.size, dtype=np.int64)
        if not (every_s > 0.0 and math.isfinite(every_s)):
            raise InvalidSamplesError(f"every_s: must be a positive number of seconds ({every_s})")
        # A row at the first sample at or after each multiple of every_s; the
        # tolerance keeps stamps like 0.001*1000 on their boundary.
        bucket = np.floor(t / every_s + 1e-9)
        prev = np.empty_like(bucket)
        prev[0] = self._bucket
        prev[1:] = bucket[:-1]
        idx = np.flatnonzero(bucket > prev).astype(np.int64)
        if self._bucket == -math.inf and idx.size and idx[0] == 0:
            idx = idx[1:]  # the very first sample opens the first interval
        return idx

    def process(
        self, t: ArrayLike, va: ArrayLike, ia: ArrayLike, every_s: float | None = None
    ) -> Estimates:
        """Filter one batch and return the estimates.

        Parameters
        ----------
        t : (N,) time stamps, s, strictly increasing and after the previous batch.
        va : (N,) armature voltage, V. ia : (N,) armature current, A.
        every_s : None for a row per sample; else a row at the end of each
            ``every_s`` interval (the first sample at or after each multiple).

        Raises
        ------
        InvalidSamplesError
            Naming the field and index; the estimator's state is unchanged.
        """
        ts, vs, cs = self._validate(t, va, ia)
        rec = self._record_indices(ts, every_s) if ts.size else np.zeros(0, np.int64)
        out = np.empty((rec.size, kn.N_OUT))
        s = self.settings
        mode = _MODES[s.discretisation]
        clip = math.inf if s.current_clip_a is None else s.current_clip_a
        counts = kn.ekf_run(
            ts, vs, cs, self._x, self._P, self._carry, self._params, self._qc,
            s.r_current_a2_s, self._p0, mode, s.max_step_s, clip, s.observable_current_a,
            rec, out,
        )  # fmt: skip
        self.counters.add(counts)
        if ts.size and every_s is not None:
            self._bucket = float(np.floor(ts[-1] / every_s + 1e-9))
        result = Estimates.from_kernel(out, self.ambient_c)
        if len(result):
            self._last = result
        return result

    # -- thermal limits ----------------------------------------------------------
    def thermal_limits(self, theta_max_k: float) -> thermal.ThermalLimits:
        """Thermal current limits from the present estimate (model.md §7).

        Uses the RMS estimated current and the mean speed of the last recorded
        interval (the heating-equivalent operating point), and the present rise.
        """
        last = self._last
        current = float(last.ia_rms_a[-1]) if last is not None else abs(float(self._x[0]))
        speed = float(last.omega_mean_rad_s[-1]) if last is not None else float(self._x[1])
        motor = self.motor.at_ambient(self.ambient_c)
        return thermal.thermal_limits(motor, current, speed, float(self._x[2]), theta_max_k)

    # -- persistence ---------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """The filter's state as plain JSON-able data (see :meth:`restore`)."""
        return {
            "version": SNAPSHOT_VERSION,
            "states": self.settings.states,
            "t_s": self.last_time_s,
            "x": self._x.tolist(),
            "P": self._P.tolist(),
            "carry": self._carry.tolist(),
            "bucket": None if self._bucket == -math.inf else self._bucket,
            "ambient_c": self.ambient_c,
        }

    def restore(self, snap: dict[str, Any]) -> None:
        """Resume exactly from a :meth:`snapshot` of an estimator with the same settings."""
        n = self.settings.states
        if snap.get("version") != SNAPSHOT_VERSION:
            raise ValueError(f"version: unsupported snapshot version {snap.get('version')!r}")
        if snap.get("states") != n:
            raise ValueError(f"states: snapshot has {snap.get('states')}, estimator has {n}")
        x = np.asarray(snap["x"], dtype=np.float64)
        p = np.asarray(snap["P"], dtype=np.float64)
        carry = np.asarray(snap["carry"], dtype=np.float64)
        if x.shape != (n,) or p.shape != (n, n) or carry.shape != (kn.N_CARRY,):
            raise ValueError("x, P, carry: shapes do not match the estimator")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(p))):
            raise ValueError("x, P: snapshot holds non-finite values")
        self.set_ambient(float(snap["ambient_c"]))
        self._x = x.copy()
        self._P = p.copy()
        self._carry = carry.copy()
        self._bucket = -math.inf if snap["bucket"] is None else float(snap["bucket"])
