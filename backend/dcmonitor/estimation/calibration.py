"""Cold-resistance calibration from a declared cold start (issue 3).

A cold-resistance error maps one-to-one onto temperature: with ``Ra0`` 6 %
off, the EKF reads the winding 15 K off for ever. At a cold start the winding
temperature is known: the ambient plus the little it has warmed since. Over
the first minutes the filter runs with its temperature set free (large
initial and process variance), so that it follows the measured resistance;
a typical two-node model (:mod:`dcmonitor.physics.warmup`), fed with the
filter's own RMS current and speed, says how much the winding has warmed.
Their ratio corrects ``Ra0``::

    Ra_measured = Ra0_cfg (1 + alpha theta_ekf) = Ra0_true (1 + alpha theta_model)
    Ra0_true    = Ra0_cfg * mean[(1 + alpha theta_ekf) / (1 + alpha theta_model)]

averaged over the window after ``settle_s`` (while the filter converges).
The single node would under-state the first minutes' warming several times
over (the winding's own capacity is a fraction of ``H``) and read it as
resistance; an extrapolation of the ratio back to the start, tried before,
amplified the filter's noise into errors of several per cent.

The reading is only as good as the resistance the free filter sees: on the
tuning half of the widened plant family (``benchmarks/accuracy.py``) thyristor
drives read it to 0.1-0.7 % (errors 0.3-0.9 % of ``Ra0``), PWM choppers sampled
at 1 kHz to 3.6-4.1 % (errors 1.6-5 %). So the reading carries that
uncertainty, and it is weighed against the configured value's
(``ra0_relative_sd``) by inverse variance: a chopper's reading moves a
datasheet value little, a thyristor drive's replaces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from dcmonitor.estimation.estimator import DriveEstimator, InvalidSamplesError
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.physics.warmup import winding_rise_k

#: The temperature set free during the window: variances in K^2 and K^2/s.
FREE_P0_K2 = 400.0
FREE_Q_K2_PER_S = 0.01
#: The least relative standard uncertainty of a calibrated Ra0, 1: what the typical
#: two-node warm-up model adds however well the resistance is read (0.35-0.9 % errors on
#: thyristor plants of the family). A calibration's own uncertainty adds the free
#: filter's: ``ColdCalibration.ra0_relative_sd``.
CALIBRATED_RA0_RELATIVE_SD = 0.005
#: A reading further than this many standard deviations from the configured Ra0 (the
#: configured value's and the reading's combined, on the log of the ratio) is what no cold
#: winding of this motor reads: a motor that was warm, or another motor. Refused.
REFUSE_SIGMAS = 3.0


def reading_z(reading: float, reading_sd: float, prior_sd: float) -> float:
    """How many standard deviations a cold reading ``reading`` (Ra0 found / configured, 1)
    lies from the configured Ra0: ``|ln reading| / sqrt(prior_sd^2 + reading_sd^2)``.

    A positive resistance known to a relative ``sd`` is taken as log-normal, so that a
    nameplate prior of 25 % admits the factors 0.47-2.1 at 3 sd, a datasheet's 5 %
    0.86-1.16 (a winding 40 K warm reads 1.16, just inside: the gate cannot tell a warm
    winding from a Ra0 within the datasheet's spread; only the evidence that the motor was
    cold can, see ``service.calibration_status``).

    >>> round(reading_z(1.16, 0.005, 0.05), 2), round(reading_z(1.06, 0.005, 0.05), 2)
    (2.95, 1.16)
    """
    return abs(math.log(reading)) / math.hypot(prior_sd, reading_sd)


#: A mean of |ia| over this long decides whether current flows (one noisy sample does not), s.
CURRENT_MEAN_S = 0.1


def _window(ts: NDArray[np.float64], dt_s: float | None) -> int:
    """Samples in ``CURRENT_MEAN_S`` at the interval ``dt_s`` (s; else the median step)."""
    if dt_s is not None:
        dt = dt_s
    else:
        dt = float(np.median(np.diff(ts))) if ts.size > 1 else CURRENT_MEAN_S
    return min(max(1, int(round(CURRENT_MEAN_S / dt))) if dt > 0 else 1, ts.size)


def current_flows(t: ArrayLike, ia: ArrayLike, threshold_a: float,
                  dt_s: float | None = None) -> NDArray[np.bool_]:  # fmt: skip
    """Per sample: the mean |ia| over the ``CURRENT_MEAN_S`` ending there reaches
    ``threshold_a`` (A). The first samples take the first full window instead.
    ``dt_s``: the sample interval when the caller knows it (a batch header), s; else
    the median of ``t``'s steps (on every batch of every drive that median cost as
    much as the filter's own bookkeeping).

    >>> current_flows([0.1, 0.2, 0.3], [0.0, 0.0, 1.0], 0.2).tolist()
    [False, False, True]
    """
    ts = np.asarray(t, dtype=np.float64)
    cs = np.ascontiguousarray(ia, dtype=np.float64)
    if ts.size == 0:
        return np.zeros(0, dtype=bool)
    return _mean_reaches(cs, _window(ts, dt_s), float(threshold_a))


def current_flow_span(t: NDArray[np.float64], ia: NDArray[np.float64], threshold_a: float,
                      dt_s: float | None = None) -> tuple[int, int] | None:  # fmt: skip
    """The first and the last sample where :func:`current_flows` is true; None if it is
    nowhere (the cold start's standstill count asks this of every batch).

    >>> current_flow_span(np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.0, 1.0, -1.0, 0.0]), 0.2)
    (1, 2)
    """
    if t.size == 0:
        return None
    cs = np.ascontiguousarray(ia, dtype=np.float64)
    first, last = _mean_reach_span(cs, _window(t, dt_s), float(threshold_a))
    return None if first < 0 else (first, last)


@njit(cache=True)
def _abs_sums(ia: NDArray[np.float64]) -> NDArray[np.float64]:
    """``c[k]``: the sum of ``|ia|`` over the first ``k`` samples (``c[0] = 0``)."""
    c = np.empty(ia.size + 1)
    c[0] = 0.0
    for i in range(ia.size):
        c[i + 1] = c[i] + abs(ia[i])
    return c


@njit(cache=True)
def _reaches(c: NDArray[np.float64], i: int, width: int, threshold: float) -> bool:
    """Whether the mean of ``|ia|`` over the ``width`` samples ending at ``i`` (the first
    ``width`` for the first samples) reaches ``threshold``, from :func:`_abs_sums`."""
    k = max(i + 1, width)
    return bool((c[k] - c[k - width]) / width >= threshold)


@njit(cache=True)
def _mean_reaches(ia: NDArray[np.float64], width: int, threshold: float) -> NDArray[np.bool_]:
    """Per sample, :func:`_reaches`; one pass, as on every batch."""
    c = _abs_sums(ia)
    out = np.empty(ia.size, dtype=np.bool_)
    for i in range(ia.size):
        out[i] = _reaches(c, i, width, threshold)
    return out


@njit(cache=True)
def _mean_reach_span(ia: NDArray[np.float64], width: int, threshold: float) -> tuple[int, int]:
    """The first and last index where :func:`_mean_reaches` is true; (-1, -1) if none."""
    c = _abs_sums(ia)
    first, last = -1, -1
    for i in range(ia.size):
        if _reaches(c, i, width, threshold):
            if first < 0:
                first = i
            last = i
    return first, last


class CalibrationRefused(InvalidSamplesError):
    """The cold start reads a factor no cold winding of the configured motor reads (beyond
    ``REFUSE_SIGMAS``, :func:`reading_z`): ``ratio`` (1) says which."""

    def __init__(self, message: str, ratio: float) -> None:
        super().__init__(message)
        self.ratio = ratio


@dataclass(frozen=True)
class ColdCalibration:
    """Outcome of a cold-start calibration."""

    ratio: float  # Ra0_true / Ra0_configured, 1: the reading weighed with the prior
    motor: MotorParameters  # the configured motor with Ra0 corrected by ``ratio``
    window_s: float  # s of samples used
    rows_used: int  # 1 s rows averaged
    model_rise_k: float  # the model's rise at the end of the window, K
    #: Relative standard uncertainty of the corrected Ra0, 1: the reading's and the
    #: configured value's (``ra0_relative_sd``) combined; the settings' new ``ra0_relative_sd``.
    ra0_relative_sd: float = CALIBRATED_RA0_RELATIVE_SD
    reading_ratio: float = math.nan  # what the window read alone, 1
    reading_sd: float = math.nan  # its relative standard uncertainty, 1


def weigh_with_prior(reading: float, reading_sd: float, prior_sd: float) -> tuple[float, float]:
    """The ratio ``Ra0_true / Ra0_configured`` from a reading (``reading`` +- ``reading_sd``)
    and the configured value (1 +- ``prior_sd``), each weighed by its inverse variance;
    returns ``(ratio, its sd)``, both relative, 1.

    A resistance the converter hides (a chopper at 1 kHz: the free filter reads it to 4 %)
    moves a datasheet value little; a thyristor drive's reading (0.1-0.7 %) replaces it.

    >>> r, sd = weigh_with_prior(1.06, 0.005, 0.02)
    >>> round(r, 4), round(sd, 4)
    (1.0565, 0.0049)
    >>> weigh_with_prior(1.06, 0.04, 0.02)[0] < 1.02
    True
    """
    w_read = 1.0 / reading_sd**2
    w_prior = 1.0 / prior_sd**2 if prior_sd > 0.0 else math.inf
    if math.isinf(w_prior):
        return 1.0, 0.0
    ratio = (w_read * reading + w_prior) / (w_read + w_prior)
    return ratio, 1.0 / math.sqrt(w_read + w_prior)


def free_settings(settings: EstimatorSettings) -> EstimatorSettings:
    """``settings`` with the temperature set free, as the calibration's filter runs: its
    range too, since the configured Ra0 is what is being checked (the widest correction,
    40 %, reads as 100 K)."""
    return settings.model_copy(
        update={
            "p0_temperature_k2": FREE_P0_K2,
            "q_temperature_k2_per_s": FREE_Q_K2_PER_S,
            "min_rise_k": -100.0,
            "max_rise_k": 400.0,
        }
    )


def cold_start_index(t: NDArray[np.float64], ia: NDArray[np.float64],
                     settings: EstimatorSettings,
                     dt_s: float | None = None) -> int | None:  # fmt: skip
    """Where the drive starts: the first sample of the first ``CURRENT_MEAN_S`` window
    with current (:func:`current_flows`); None if current never flows."""
    on = np.flatnonzero(current_flows(t, ia, settings.observable_current_a, dt_s))
    if on.size == 0:
        return None
    return max(0, int(on[0]) - _window(t, dt_s) + 1)


class ColdStartWindow:
    """:func:`calibrate_cold_start` fed a batch at a time, from the drive's start at
    ``t0_s`` (s). What it holds is small (the free filter's state and the 1 s rows so
    far, about 40 bytes a second), so a checkpoint carries it: a window in progress
    survives a restart or a takeover (:meth:`snapshot`, :meth:`restore`)."""

    def __init__(self, motor: MotorParameters, settings: EstimatorSettings, t0_s: float, *,
                 ambient_c: float = 20.0, window_s: float = 300.0,
                 settle_s: float = 30.0) -> None:  # fmt: skip
        self.motor, self.settings, self.t0_s = motor, settings, float(t0_s)
        self.ambient_c, self.window_s, self.settle_s = ambient_c, window_s, settle_s
        self._est = DriveEstimator(motor, free_settings(settings), ambient_c=ambient_c)
        self._rows = np.zeros((5, 0))  # (5, n), a row a second: t, rms, speed, rise, obs
        self.last_t_s: float | None = None  # the last sample taken, s

    @property
    def end_s(self) -> float:
        """Where the window ends, s."""
        return self.t0_s + self.window_s

    def feed(self, t: NDArray[np.float64], va: NDArray[np.float64],
             ia: NDArray[np.float64], dt_s: float | None = None) -> bool:  # fmt: skip
        """Take the batch's samples up to :attr:`end_s`; True once the window is full (a
        sample at or past its end has come). ``dt_s``: the batch's sample interval, s, where
        the caller knows it (else the filter takes the median step of ``t`` for its
        warnings, which costs a batch of 1000 samples as much as its filtering)."""
        end = int(np.searchsorted(t, self.end_s, side="right"))
        if end > 0:
            rows = self._est.process(t[:end], va[:end], ia[:end], every_s=1.0,
                                     sample_interval_s=dt_s)  # fmt: skip
            if rows.t_s.size:  # one array kept (a row a second), however short the batches
                obs = rows.observable.astype(np.float64)
                new = np.vstack([rows.t_s, rows.ia_rms_a, rows.omega_mean_rad_s,
                                 rows.theta_k, obs])  # fmt: skip
                self._rows = np.hstack([self._rows, new])
            self.last_t_s = float(t[end - 1])
        return t.size > 0 and float(t[-1]) >= self.end_s

    def result(self) -> ColdCalibration:
        """The calibration from the samples taken (see :func:`calibrate_cold_start`)."""
        if self.last_t_s is None:
            raise InvalidSamplesError(
                "window_s: 0 s of observed running; a cold-start calibration needs current"
            )
        t, rms, speed, rise, obs = self._rows
        use = (t - self.t0_s > self.settle_s) & (obs > 0.5)
        needed = int(0.8 * (self.window_s - self.settle_s))
        if int(use.sum()) < needed:
            raise InvalidSamplesError(
                f"window_s: {int(use.sum())} s of observed running after {self.settle_s:g} s "
                f"of settling; a cold-start calibration needs {needed} s with current"
            )
        m = self.motor.at_ambient(self.ambient_c)
        try:
            model = winding_rise_k(m, t, rms, speed, t0_s=self.t0_s)
        except ValueError as e:
            raise InvalidSamplesError(f"window_s: {e}") from e
        reading = float(np.mean((1.0 + m.alpha * rise[use]) / (1.0 + m.alpha * model[use])))
        # The free filter's sd of the rise at the window's end, as a relative resistance.
        free_sd_k = math.sqrt(max(float(self._est.covariance[2, 2]), 0.0))
        read_sd = math.hypot(m.alpha * free_sd_k / (1.0 + m.alpha * float(model[-1])),
                             CALIBRATED_RA0_RELATIVE_SD)  # fmt: skip
        prior_sd = self.settings.ra0_relative_sd
        z = reading_z(reading, read_sd, prior_sd) if reading > 0.0 else math.inf
        if z > REFUSE_SIGMAS:
            warm_k = (reading - 1.0) / m.alpha if m.alpha > 0.0 else math.nan
            why = (f"Either the motor was not cold (about {warm_k:+.0f} K, if Ra0 is as "
                   "configured) or it is not this motor" if reading > 1.0 else
                   "A winding cannot be colder than its ambient: the configured Ra0 or "
                   "ambient is wrong, or it is not this motor")  # fmt: skip
            raise CalibrationRefused(
                f"Ra0: the cold start reads {reading:.3f} x the configured {self.motor.Ra0} "
                f"ohm (+-{read_sd:.1%}), {z:.1f} sd from it with the configured "
                f"{prior_sd:.1%}: no cold winding of this motor reads that. {why}",
                reading,
            )
        ratio, sd = weigh_with_prior(reading, read_sd, prior_sd)
        corrected = MotorParameters.model_validate({**self.motor.model_dump(),
                                                    "Ra0": self.motor.Ra0 * ratio})  # fmt: skip
        return ColdCalibration(ratio, corrected, self.last_t_s - self.t0_s, int(use.sum()),
                               float(model[-1]), sd, reading, read_sd)  # fmt: skip

    def snapshot(self) -> dict[str, Any]:
        """What :meth:`restore` needs besides the motor and settings (arrays as numpy)."""
        # The rows are replaced, never changed in place: the snapshot may share them.
        return {"t0_s": self.t0_s, "ambient_c": self.ambient_c, "window_s": self.window_s,
                "settle_s": self.settle_s, "last_t_s": self.last_t_s, "rows": self._rows,
                "filter": self._est.snapshot(arrays=True)}  # fmt: skip

    @classmethod
    def restore(cls, motor: MotorParameters, settings: EstimatorSettings,
                snap: dict[str, Any]) -> ColdStartWindow:  # fmt: skip
        """The window of :meth:`snapshot`, for the same motor and settings (else the free
        filter's state is refused: ``ValueError``)."""
        w = cls(motor, settings, float(snap["t0_s"]), ambient_c=float(snap["ambient_c"]),
                window_s=float(snap["window_s"]), settle_s=float(snap["settle_s"]))  # fmt: skip
        w._est.restore(snap["filter"])
        w._rows = np.asarray(snap["rows"], dtype=np.float64).reshape(5, -1)
        last = snap["last_t_s"]
        w.last_t_s = None if last is None else float(last)
        return w


def calibrate_cold_start(
    motor: MotorParameters,
    settings: EstimatorSettings,
    t: ArrayLike,
    va: ArrayLike,
    ia: ArrayLike,
    *,
    ambient_c: float = 20.0,
    window_s: float = 300.0,
    settle_s: float = 30.0,
) -> ColdCalibration:
    """Correct ``Ra0`` from the first ``window_s`` of samples after a cold start.

    Parameters
    ----------
    motor, settings : the drive's configuration.
    t, va, ia : samples (s, V, A) from the cold start on; only the first
        ``window_s`` are used.
    ambient_c : degC; the winding is at ambient at ``t[0]``.
    window_s, settle_s : calibration window and the part skipped while the
        filter converges, s.

    The window starts at the first sample with current (a drive may stand
    idle after the declared cold start); at least 80 % of the
    ``window_s - settle_s`` seconds after settling must be observed running.
    The same as feeding the samples to a :class:`ColdStartWindow` batch by batch.

    Raises
    ------
    InvalidSamplesError
        If the window holds too little observed running; :class:`CalibrationRefused`
        (a subclass) if the reading lies beyond ``REFUSE_SIGMAS`` (:func:`reading_z`; not a cold
        motor, or the wrong motor).
    """
    ts = np.asarray(t, dtype=np.float64)
    vs = np.asarray(va, dtype=np.float64)
    cs = np.asarray(ia, dtype=np.float64)
    # The winding stays at ambient while the drive stands idle: the model starts where
    # the drive does.
    start = cold_start_index(ts, cs, settings)
    if start is None or ts.size - start < 2:
        raise InvalidSamplesError(
            "window_s: 0 s of observed running; a cold-start calibration needs current"
        )
    w = ColdStartWindow(motor, settings, float(ts[start]), ambient_c=ambient_c,
                        window_s=window_s, settle_s=settle_s)  # fmt: skip
    w.feed(ts[start:], vs[start:], cs[start:])
    return w.result()
