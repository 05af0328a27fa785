"""Replay recorded samples through a drive's estimator (the engine of ``dcmonitor replay``).

Takes parsed samples (time s, va V, ia A, optional ambient degC), runs one
:class:`~dcmonitor.estimation.estimator.DriveEstimator` over them in chunks,
and returns one row per ``every_s`` interval with the thermal limits of that
moment. No file I/O here: the CLI reads and writes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.estimation.results import Estimates
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics import thermal
from dcmonitor.physics.parameters import MotorParameters

FloatArray = NDArray[np.float64]

#: Output columns and their units, in file order.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("t", "s, end of the interval"),
    ("omega", "rad/s, speed"),
    ("theta", "K, armature temperature rise above ambient"),
    ("ia_hat", "A, filtered armature current"),
    ("temperature_c", "degC, absolute armature temperature"),
    ("i_continuous_a", "A, continuous thermal current limit at the interval's mean speed"),
    ("observable", "1 if most of the interval had current, 0 if the model ran open loop"),
    ("ia_rms_a", "A, RMS estimated current over the interval"),
    ("time_to_limit_s", "s, time to theta_max at the interval's RMS current (inf: never)"),
    ("innovation_rms_a", "A, RMS innovation over the interval"),
    ("ambient_c", "degC, ambient"),
    (
        "temperature_sd_k",
        "K, standard deviation of the armature temperature estimate from the "
        "filter's covariance and the uncertainty of Ra0 (the same for theta and temperature_c)",
    ),
    (
        "implausible_fraction",
        "1, fraction of the interval's samples flagged implausible (a frozen, flat-topped, "
        "sign-reversed or lost current channel): the estimate was held as a model prediction",
    ),
)

#: An ambient reading that moves by less than this is not a change, K.
AMBIENT_STEP_K = 0.05


@dataclass(frozen=True)
class ReplayResult:
    """Rows of the replay, as columns named as in :data:`COLUMNS`."""

    columns: dict[str, FloatArray]
    warnings: list[str]
    clipped: int
    gaps: int
    numeric_resets: int
    implausible: int = 0  # samples flagged implausible (held as a prediction)
    episodes: int = 0  # flagged episodes

    def matrix(self) -> FloatArray:
        return np.column_stack([self.columns[name] for name, _ in COLUMNS])


def _segments(ambient: FloatArray | None, n: int) -> list[tuple[int, int, float | None]]:
    """Split the rows where the ambient moves by more than AMBIENT_STEP_K."""
    if ambient is None or n == 0:
        return [(0, n, None)]
    out: list[tuple[int, int, float | None]] = []
    start = 0
    ref = float(ambient[0])
    changes = np.flatnonzero(np.abs(np.diff(ambient)) > 0.0) + 1
    for k in changes:
        if abs(float(ambient[k]) - ref) > AMBIENT_STEP_K:
            out.append((start, int(k), ref))
            start, ref = int(k), float(ambient[k])
    out.append((start, n, ref))
    return out


def replay(
    t: FloatArray,
    va: FloatArray,
    ia: FloatArray,
    *,
    motor: MotorParameters | None = None,
    settings: EstimatorSettings | None = None,
    ambient_c: float | FloatArray = 20.0,
    every_s: float = 1.0,
    theta_max_k: float = 105.0,
    chunk_rows: int = 1_000_000,
    progress: Callable[[int], None] | None = None,
) -> ReplayResult:
    """Run the estimator over a whole recording.

    Parameters
    ----------
    t, va, ia : (N,) arrays: time s, armature voltage V, armature current A
        (interval means stamped at each interval's end unless ``settings`` says otherwise).
    motor : MotorParameters (default: the paper's motor).
    settings : EstimatorSettings (default settings).
    ambient_c : ambient, degC: a constant or an (N,) array.
    every_s : output interval, s. theta_max_k : permitted rise for the limits, K.
    progress : called with the number of rows done after each chunk.
    """
    motor = motor or MotorParameters()
    if isinstance(ambient_c, np.ndarray):
        ambient: FloatArray | None = ambient_c
        first_ambient = float(ambient_c[0]) if ambient_c.size else 20.0
    else:
        ambient, first_ambient = None, float(ambient_c)
    est = DriveEstimator(motor, settings or EstimatorSettings(), ambient_c=first_ambient)
    parts: list[Estimates] = []
    done = 0
    for start, stop, amb in _segments(ambient, t.size):
        if amb is not None:
            est.set_ambient(amb)
        for lo in range(start, stop, chunk_rows):
            hi = min(lo + chunk_rows, stop)
            out = est.process(t[lo:hi], va[lo:hi], ia[lo:hi], every_s=every_s)
            if len(out):
                parts.append(out)
            done += hi - lo
            if progress is not None:
                progress(done)
    columns = _rows(parts, motor, theta_max_k)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    c = est.counters
    return ReplayResult(
        columns, est.warnings(dt) if dt > 0 else [], c.clipped, c.gaps, c.numeric_resets,
        c.flagged, c.episodes,
    )  # fmt: skip


def _rows(
    parts: list[Estimates], motor: MotorParameters, theta_max_k: float
) -> dict[str, FloatArray]:
    names = [name for name, _ in COLUMNS]
    if not parts:
        return {name: np.zeros(0) for name in names}
    cols: dict[str, list[FloatArray]] = {name: [] for name in names}
    for e in parts:
        m = motor.at_ambient(e.ambient_c)
        i_cont = np.array(
            [thermal.continuous_current_limit_a(m, w, theta_max_k) for w in e.omega_mean_rad_s]
        )
        t_lim = np.array(
            [
                thermal.time_to_limit_s(m, i, w, th, theta_max_k)
                for i, w, th in zip(e.ia_rms_a, e.omega_mean_rad_s, e.theta_k, strict=True)
            ]
        )
        cols["t"].append(e.t_s)
        cols["omega"].append(e.omega_rad_s)
        cols["theta"].append(e.theta_k)
        cols["ia_hat"].append(e.ia_hat_a)
        cols["temperature_c"].append(e.temperature_c)
        cols["i_continuous_a"].append(i_cont)
        cols["observable"].append(e.observable.astype(np.float64))
        cols["ia_rms_a"].append(e.ia_rms_a)
        cols["time_to_limit_s"].append(t_lim)
        cols["innovation_rms_a"].append(e.innovation_rms_a)
        cols["ambient_c"].append(np.full(len(e), e.ambient_c))
        cols["temperature_sd_k"].append(e.temperature_sd_k)
        cols["implausible_fraction"].append(e.flagged_fraction)
    return {name: np.concatenate(v) for name, v in cols.items()}
