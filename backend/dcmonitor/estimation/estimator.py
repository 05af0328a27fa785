"""One drive's estimator: validates samples, runs the kernel, keeps the state.

``DriveEstimator.process(t, va, ia)`` consumes a batch (time s, armature
voltage V, armature current A; interval means stamped at each interval's end
by default) and returns estimates per sample or at the end of each
``every_s`` interval. A batch is validated whole before any of it reaches the
filter: a bad batch raises :class:`InvalidSamplesError` and changes nothing.
Finite samples that no state the model allows explains (a frozen, flat-topped,
sign-reversed or lost current channel) are accepted, flagged and held as a
prediction by the kernel (:mod:`dcmonitor.estimation.plausibility`); see
:attr:`DriveEstimator.data_quality`.
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dcmonitor.estimation import kernel as kn
from dcmonitor.estimation import layout as lay
from dcmonitor.estimation import samples
from dcmonitor.estimation.results import (
    Counters,
    DataQuality,
    Estimates,
    ImplausibleEpisode,
)
from dcmonitor.estimation.sampling_lock import SamplingLock
from dcmonitor.estimation.settings import (
    INSTANTANEOUS_MIN_RATE_HZ,
    PLAUSIBILITY_FIELDS,
    EstimatorSettings,
)
from dcmonitor.physics import thermal
from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]
SNAPSHOT_VERSION = 1
#: A DC-resistance reading this recent (s) makes the locked ripple's uncertainty moot.
LOCKED_DC_S = 60.0
_MODES = {"zoh": lay.ZOH, "trapezoid": lay.TRAPEZOID, "crank_nicolson": lay.CRANK_NICOLSON}


class InvalidSamplesError(ValueError):
    """A batch of samples was refused; the message names the field and index."""


def parameter_vector(p: MotorParameters) -> FloatArray:
    """Pack motor parameters in the kernel's order (``kernel.RA0`` ... ``kernel.BF``)."""
    return np.array([p.Ra0, p.La, p.ke, p.kt, p.alpha, p.k0, p.kT, p.k_ir, p.H, p.J, p.b])


#: How many standard uncertainties of Ra0 the temperature's range is widened by: a
#: resistance within them of the configured one is a motor of this type, not an
#: implausible reading (the calibration's gate is as wide).
RANGE_RA0_SIGMAS = 2.5
#: ... of at most this relative uncertainty, 1: the range admits a Ra0 5 % off; a motor
#: further off reads as out of range until calibrated (a wider range would let point
#: samples and wrong motors drive the estimate further before they are held).
RANGE_RA0_SD_MAX = 0.02


def rise_range_k(s: EstimatorSettings, alpha_per_k: float) -> tuple[float, float]:
    """The temperature rises the filter allows, K: ``min_rise_k .. max_rise_k`` widened by
    the rise error ``RANGE_RA0_SIGMAS`` uncertainties of Ra0 read as (see
    ``ra0_relative_sd``, at most ``RANGE_RA0_SD_MAX``), so that a motor whose Ra0 is that
    far off its datasheet is not taken for an implausible one.

    >>> rise_range_k(EstimatorSettings(), 0.004)
    (-31.5, 222.5)
    """
    sd = min(s.ra0_relative_sd, RANGE_RA0_SD_MAX)
    m = RANGE_RA0_SIGMAS * sd / alpha_per_k if alpha_per_k > 0.0 else 0.0
    lo, hi = s.min_rise_k, s.max_rise_k
    return lo - (1.0 + alpha_per_k * lo) * m, hi + (1.0 + alpha_per_k * hi) * m


def plausibility_vector(s: EstimatorSettings, alpha_per_k: float) -> FloatArray:
    """Pack the data-quality settings in the kernel's order (``layout.PL_*``), with the
    rise range for a copper coefficient ``alpha_per_k`` (1/K)."""
    v = np.zeros(lay.N_PL)
    v[lay.PL_ENABLED] = 1.0 if s.plausibility_checks else 0.0
    v[lay.PL_WINDOW_S] = s.plausibility_window_s
    v[lay.PL_NIS_ON] = s.implausible_nis
    v[lay.PL_NIS_OFF] = s.plausible_nis
    v[lay.PL_STUCK_STEP_A] = s.stuck_current_step_a
    v[lay.PL_STUCK_ON] = s.stuck_fraction
    v[lay.PL_FROZEN_S] = s.frozen_current_s
    v[lay.PL_FROZEN_V] = s.frozen_voltage_span_v
    v[lay.PL_DC_A] = s.implausible_dc_current_a
    v[lay.PL_PERSIST_S] = s.implausible_persist_s
    v[lay.PL_CLEAR_S] = s.plausible_clear_s
    v[lay.PL_GRACE_S] = s.plausibility_grace_s
    v[lay.PL_RISE_MIN], v[lay.PL_RISE_MAX] = rise_range_k(s, alpha_per_k)
    v[lay.PL_RISE_MIN_STRICT], v[lay.PL_RISE_MAX_STRICT] = s.min_rise_k, s.max_rise_k
    v[lay.PL_RANGE_HOLD_S] = s.range_hold_s
    v[lay.PL_ZERO_A] = s.zero_current_a if s.zero_current_readings else 0.0
    v[lay.PL_EMF_VAR] = s.emf_voltage_sd_v**2
    v[lay.PL_DC_WINDOW_S] = s.dc_resistance_window_s
    return v


def _as_samples(name: str, values: ArrayLike) -> FloatArray:
    arr = np.ascontiguousarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise InvalidSamplesError(f"{name}: expected a 1-D sequence, got shape {arr.shape}")
    k = samples.first_non_finite(arr)
    if k >= 0:
        raise InvalidSamplesError(f"{name}[{k}]: not a finite number ({float(arr[k])})")
    return arr


class DriveEstimator:
    """The EKF of one drive, with its state carried between batches.

    Parameters
    ----------
    motor : MotorParameters, ``Ra0`` at ``motor.reference_temperature_c``.
    settings : EstimatorSettings
    ambient_c : ambient temperature, degC (temperatures are rises above it).
    initial_rise_k : armature temperature rise at start, K (0: at ambient).
    initial_speed_rad_s : speed at start, rad/s (0: at rest).

    Raises
    ------
    InvalidSamplesError
        If an initial value is not finite or the ambient is outside -60..100 degC.

    Examples
    --------
    >>> est = DriveEstimator(MotorParameters())
    >>> out = est.process([0.001, 0.002], [10.0, 10.0], [2.0, 2.0])
    >>> len(out)
    2
    """

    def __init__(
        self,
        motor: MotorParameters | None = None,
        settings: EstimatorSettings | None = None,
        ambient_c: float = 20.0,
        initial_rise_k: float = 0.0,
        initial_speed_rad_s: float = 0.0,
    ) -> None:
        self._motor = motor or MotorParameters()
        self._settings = settings or EstimatorSettings()
        _check_ambient(ambient_c)
        for name, value in (("initial_rise_k", initial_rise_k),
                            ("initial_speed_rad_s", initial_speed_rad_s)):  # fmt: skip
            if not math.isfinite(value):
                raise InvalidSamplesError(f"{name}: not a finite number ({value})")
        self._ambient_c = float(ambient_c)
        self._thermal_motor = self._motor.at_ambient(ambient_c)
        self._params = parameter_vector(self._thermal_motor)
        n = self._settings.states
        self._qc = np.array(self._settings.process_noise(), dtype=np.float64)
        self._p0 = np.array(self._settings.initial_variances(), dtype=np.float64)
        self._x = np.zeros(n)
        self._x[1] = initial_speed_rad_s
        self._x[2] = initial_rise_k
        if n == 5:
            self._x[4] = 1.0  # the configured inductance, until the ripple says otherwise
        self._P = np.diag(self._p0)
        self._pl = plausibility_vector(self._settings, self._motor.alpha)
        self._carry = np.zeros(lay.N_CARRY)
        self._carry[lay.CARRY_W_AVG] = initial_speed_rad_s
        self._every: float | None = None  # the every_s the bucket index refers to
        self._bucket = -math.inf  # index of the last every_s boundary passed
        self._interval_s = math.nan  # median sample interval of the last batch, s
        self._fingerprint: str | None = None
        self._lock = SamplingLock()  # relearned in minutes after a restore: not in a snapshot
        self.counters = Counters()

    # -- configuration and state ---------------------------------------------------
    @property
    def motor(self) -> MotorParameters:
        return self._motor

    @property
    def settings(self) -> EstimatorSettings:
        return self._settings

    @property
    def ambient_c(self) -> float:
        """Ambient temperature, degC (change it with :meth:`set_ambient`)."""
        return self._ambient_c

    @property
    def state_finite(self) -> bool:
        """Whether every element of :attr:`state` is finite."""
        return samples.first_non_finite(self._x) < 0

    @property
    def state(self) -> FloatArray:
        """Present state ``[ia (A), omega (rad/s), theta (K)(, TL (N*m)(, La_cfg/La (1)))]``
        (a copy)."""
        return self._x.copy()

    @property
    def covariance(self) -> FloatArray:
        """Present error covariance, in the units of ``state`` squared (a copy)."""
        return self._P.copy()

    @property
    def last_time_s(self) -> float | None:
        """Time stamp of the last sample processed, s (None before the first)."""
        return float(self._carry[lay.CARRY_T]) if self._carry[lay.CARRY_INIT] else None

    @property
    def operating_point(self) -> tuple[float, float]:
        """Heating-equivalent current (A, RMS) and mean speed (rad/s) over the last ~1 s."""
        if not self._carry[lay.CARRY_INIT]:
            return abs(float(self._x[0])), float(self._x[1])
        c = self._carry
        return math.sqrt(max(c[lay.CARRY_I2_AVG], 0.0)), float(c[lay.CARRY_W_AVG])

    @property
    def data_quality(self) -> DataQuality:
        """Whether the samples are plausible now: flagged or not, since when (the time of
        the last good state the estimate carries, s) and which checks fired."""
        c = self._carry
        if c[lay.DQ_FLAG] == 0.0:
            return DataQuality(plausible=True)
        return DataQuality(plausible=False, since_s=float(c[lay.DQ_GOOD_T]),
                           flagged_at_s=float(c[lay.DQ_FLAG_T]),
                           checks=int(c[lay.DQ_REASON]))  # fmt: skip

    @property
    def last_implausible_episode(self) -> ImplausibleEpisode | None:
        """The last flagged episode that has ended (None if none has since the start)."""
        c = self._carry
        if c[lay.DQ_END_T] == 0.0:
            return None
        return ImplausibleEpisode(since_s=float(c[lay.DQ_END_GOOD_T]),
                                  flagged_at_s=float(c[lay.DQ_END_FLAG_T]),
                                  ended_at_s=float(c[lay.DQ_END_T]),
                                  checks=int(c[lay.DQ_END_REASON]))  # fmt: skip

    @property
    def held(self) -> bool:
        """Whether the estimate is a prediction held for data quality (flagged, or a hold
        not yet long enough to be)."""
        return bool(self._carry[lay.DQ_HOLD] != 0.0)

    def set_ambient(self, ambient_c: float) -> None:
        """Change the ambient, degC, keeping the absolute winding temperature continuous."""
        _check_ambient(ambient_c)
        motor = self._motor.at_ambient(ambient_c)
        params = parameter_vector(motor)
        self._x[2] -= ambient_c - self._ambient_c
        self._params, self._thermal_motor = params, motor
        self._ambient_c = float(ambient_c)

    @property
    def sampling_warnings(self) -> list[str]:
        """Problems with how this drive is sampled, judged from the last batch."""
        return self.warnings(self._interval_s) if math.isfinite(self._interval_s) else []

    def warnings(self, sample_interval_s: float) -> list[str]:
        """Human-readable warnings for samples every ``sample_interval_s`` s."""
        out = []
        rate = 1.0 / sample_interval_s
        if self._settings.sample_semantics == "instantaneous" and rate < INSTANTANEOUS_MIN_RATE_HZ:
            out.append(
                f"instantaneous samples at {rate:.0f} Hz alias the converter's firing edges; "
                f"use interval means or sample at >= {INSTANTANEOUS_MIN_RATE_HZ:.0f} Hz"
            )
        if sample_interval_s > self._settings.max_step_s:
            out.append(
                f"samples every {sample_interval_s:g} s exceed max_step_s = "
                f"{self._settings.max_step_s:g} s: every step is bridged as a gap"
            )
        if self._lock.locked:
            out.append(
                "the sample clock is locked to the converter's ripple: the ripple's harmonics "
                "above half the sample rate alias onto it at a fixed phase and read the "
                "resistance a few per cent off (the temperature's sd says so); sample at "
                ">= 2 kHz, or let the gateway's clock run free of the mains"
            )
        return out

    @property
    def sampling_locked(self) -> bool | None:
        """Whether the sample clock is locked to the converter's ripple (None: not yet
        known, minutes after the start; see :mod:`.sampling_lock`)."""
        return self._lock.locked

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
        k = samples.first_not_increasing(ts)
        if k >= 0:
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
        if every_s != self._every:
            # A new interval length: continue from the boundary the last sample passed.
            last = self.last_time_s
            self._bucket = -math.inf if last is None else math.floor(last / every_s + 1e-9)
            self._every = every_s
        # A row at the first sample at or after each multiple of every_s.
        return samples.row_starts(t, every_s, float(self._bucket))  # one compiled signature

    def process(
        self,
        t: ArrayLike,
        va: ArrayLike,
        ia: ArrayLike,
        every_s: float | None = None,
        sample_interval_s: float | None = None,
    ) -> Estimates:
        """Filter one batch and return the estimates.

        Parameters
        ----------
        t : (N,) time stamps, s, strictly increasing and after the previous batch.
        va : (N,) armature voltage, V. ia : (N,) armature current, A.
        every_s : None for a row per sample; else a row at the end of each
            ``every_s`` interval (the first sample at or after each multiple).
        sample_interval_s : the batch's sample interval, s, where its header states it
            (else the median step of ``t``): judges how the drive is sampled.

        Raises
        ------
        InvalidSamplesError
            Naming the field and index; the estimator's state is unchanged.
        """
        ts, vs, cs = self._validate(t, va, ia)
        rec = self._record_indices(ts, every_s) if ts.size else np.zeros(0, np.int64)
        out = np.empty((rec.size, lay.N_OUT))
        s = self._settings
        clip = math.inf if s.current_clip_a is None else s.current_clip_a
        # Overflow inside the kernel is caught and undone there; with NUMBA_DISABLE_JIT
        # numpy would also warn about it.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            counts = kn.ekf_run(
                ts, vs, cs, self._x, self._P, self._carry, self._params, self._qc,
                s.r_current_a2_s, self._p0, _MODES[s.discretisation], s.max_step_s, clip,
                s.observable_current_a, rec, out, self._pl,
            )  # fmt: skip
        self.counters.add(counts)
        self._lock.update(ts, vs)
        if sample_interval_s is not None:
            self._interval_s = float(sample_interval_s)
        elif ts.size > 1:
            self._interval_s = float(np.median(np.diff(ts)))
        if ts.size and every_s is not None:
            self._bucket = float(np.floor(ts[-1] / every_s + 1e-9))
        return Estimates.from_kernel(out, self._ambient_c,
                                     self._ra0_variance_k2(out[:, lay.OUT_THETA]))  # fmt: skip

    def _ra0_variance_k2(self, theta_k: Any) -> Any:
        """Variance of the temperature from what the filter cannot see, at rises ``theta_k``
        (K, an array or one rise), K^2: the Ra0 uncertainty, and, while the sample clock is
        locked to the ripple and no DC-resistance reading has come for ``LOCKED_DC_S``, the
        ripple's aliased reading of the resistance (``locked_ripple_relative_sd``).

        ``R = Ra0 (1 + alpha theta)``: a relative error ``e`` of the resistance reads as a
        rise error ``(1 + alpha theta) e / alpha``.
        """
        alpha = float(self._params[lay.ALPHA])
        if alpha <= 0.0:
            return np.zeros_like(theta_k)
        rel2 = self._settings.ra0_relative_sd**2
        last_dc = float(self._carry[lay.DCR_LAST_T])
        now = self.last_time_s
        if self._lock.locked and (now is None or last_dc == 0.0 or now - last_dc > LOCKED_DC_S):
            rel2 += self._settings.locked_ripple_relative_sd**2
        sd = (1.0 + alpha * theta_k) / alpha
        return sd * sd * rel2

    @property
    def temperature_sd_k(self) -> float:
        """Standard deviation of the present temperature estimate, K: the filter's own
        combined with the uncertainty of the configured Ra0 (see ``ra0_relative_sd``) and,
        where the sample clock is locked to the ripple, of its aliased resistance."""
        extra = float(self._ra0_variance_k2(float(self._x[2])))
        return math.sqrt(max(float(self._P[2, 2]), 0.0) + extra)

    # -- thermal limits ----------------------------------------------------------
    @property
    def thermal_motor(self) -> MotorParameters:
        """The motor the thermal limits are computed with (at the drive's ambient, with the
        thermal parameters refined in operation once applied)."""
        return self._thermal_motor

    def thermal_limits(self, theta_max_k: float) -> thermal.ThermalLimits:
        """Thermal current limits from the present estimate (model.md §7).

        Uses the heating-equivalent operating point of the last ~1 s
        (:attr:`operating_point`) and the present temperature rise.
        """
        current, speed = self.operating_point
        return thermal.thermal_limits(self._thermal_motor, current, speed, float(self._x[2]),
                                      theta_max_k)  # fmt: skip

    def rest_until(self, t_s: float) -> None:
        """Carry the state over a downtime of the monitor to ``t_s`` (s): the drive is
        taken to have stood still with no current, cooling by the model open loop, as a
        protection relay with thermal memory does after an outage (model.md §7).

        The temperature follows the exact single-node cooling at zero speed; current,
        speed and load torque are at rest, with their initial variances (unknown); the
        temperature's variance grows by its process noise. Nothing is done if ``t_s`` is
        not after the last sample.
        """
        last = self.last_time_s
        if last is None or not math.isfinite(t_s) or t_s <= last:
            return
        h = t_s - last
        motor = self._thermal_motor
        theta = thermal.rise_after_k(motor, 0.0, 0.0, float(self._x[2]), h)
        var_theta = float(self._P[2, 2]) + float(self._qc[2]) * h
        n = self._settings.states
        lam = float(self._x[4]) if n == 5 else 0.0
        var_lam = float(self._P[4, 4]) + float(self._qc[4]) * h if n == 5 else 0.0
        self._x[:] = 0.0
        self._x[2] = theta
        self._P = np.diag(self._p0)
        self._P[2, 2] = var_theta
        if n == 5:  # the motor's inductance did not change while the monitor was down
            self._x[4] = lam
            self._P[4, 4] = var_lam
        self._carry[lay.CARRY_T] = t_s
        self._carry[lay.CARRY_VA] = 0.0
        self._carry[lay.CARRY_I2_AVG] = 0.0
        self._carry[lay.CARRY_W_AVG] = 0.0
        # A fresh start for the data-quality checks: no hold, no good state from before.
        self._carry[lay.DQ_HOLD :] = 0.0
        self._carry[lay.DQ_GRACE_T] = t_s + self._settings.plausibility_grace_s

    # -- persistence ---------------------------------------------------------------
    def fingerprint(self) -> str:
        """Hash of the motor parameters and settings a snapshot was taken with (the
        data-quality settings only where they differ from their defaults, so that snapshots
        of the versions before them still match). Worked out once: both are fixed."""
        if self._fingerprint is None:
            self._fingerprint = self._hash()
        return self._fingerprint

    def _hash(self) -> str:
        s = self._settings
        same = {k for k in PLAUSIBILITY_FIELDS
                if getattr(s, k) == EstimatorSettings.model_fields[k].default}  # fmt: skip
        text = self._motor.model_dump_json() + s.model_dump_json(exclude=same)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def snapshot(self, arrays: bool = False) -> dict[str, Any]:
        """The filter's state as plain JSON-able data (see :meth:`restore`); with ``arrays``
        the state vectors are numpy copies instead of lists (cheaper, and exact for an
        encoder that writes them as binary)."""

        def pack(a: FloatArray) -> Any:
            return a.copy() if arrays else a.tolist()

        return {
            "version": SNAPSHOT_VERSION,
            "states": self._settings.states,
            "parameters": self.fingerprint(),
            "t_s": self.last_time_s,
            "x": pack(self._x),
            "P": pack(self._P),
            "carry": pack(self._carry),
            "every_s": self._every,
            "bucket": None if self._bucket == -math.inf else self._bucket,
            "ambient_c": self._ambient_c,
        }

    def restore(self, snap: dict[str, Any], *, other_parameters: bool = False) -> None:
        """Resume exactly from a :meth:`snapshot`.

        The snapshot is checked whole before anything changes. One taken with
        other motor parameters or settings is refused unless
        ``other_parameters`` (e.g. after a deliberate reconfiguration, keeping
        the thermal memory).

        Raises
        ------
        ValueError
            Naming the offending field; the estimator is unchanged.
        """
        n = self._settings.states
        if snap.get("version") != SNAPSHOT_VERSION:
            raise ValueError(f"version: unsupported snapshot version {snap.get('version')!r}")
        if snap.get("states") != n:
            raise ValueError(f"states: snapshot has {snap.get('states')}, estimator has {n}")
        if not other_parameters and snap.get("parameters") != self.fingerprint():
            raise ValueError("parameters: snapshot was taken with other motor parameters/settings")
        try:
            x = np.asarray(snap["x"], dtype=np.float64)
            p = np.asarray(snap["P"], dtype=np.float64)
            carry = np.asarray(snap["carry"], dtype=np.float64)
            ambient = float(snap["ambient_c"])
            every = None if snap.get("every_s") is None else float(snap["every_s"])
            bucket = -math.inf if snap.get("bucket") is None else float(snap["bucket"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"snapshot: malformed ({e})") from e
        if carry.shape in ((lay.N_CARRY_V1,), (lay.N_CARRY_V2,)):
            # From before the data-quality checks, or before the range check and the
            # zero-current readings: they start idle.
            carry = np.concatenate([carry, np.zeros(lay.N_CARRY - carry.size)])
        if x.shape != (n,) or p.shape != (n, n) or carry.shape != (lay.N_CARRY,):
            raise ValueError("x, P, carry: shapes do not match the estimator")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(p)) and np.all(np.isfinite(carry))):
            raise ValueError("x, P, carry: snapshot holds non-finite values")
        if not np.array_equal(p, p.T):
            raise ValueError("P: not symmetric")
        try:
            np.linalg.cholesky(p)
        except np.linalg.LinAlgError as e:
            raise ValueError("P: not positive definite") from e
        _check_ambient(ambient)
        self._thermal_motor = self._motor.at_ambient(ambient)
        self._params = parameter_vector(self._thermal_motor)
        self._ambient_c = ambient
        self._x = x.copy()
        self._P = p.copy()
        self._carry = carry.copy()
        self._every = every
        self._bucket = bucket


def _check_ambient(ambient_c: float) -> None:
    if not (math.isfinite(ambient_c) and -60.0 <= ambient_c <= 100.0):
        raise InvalidSamplesError(f"ambient_c: {ambient_c} degC is outside -60..100 degC")
