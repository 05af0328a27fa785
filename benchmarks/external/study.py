"""The estimator on plants nobody here wrote: the rows ``make accuracy`` prints apart.

Three sources, none built from the filter's equations:

- ``validation``: the independent thyristor-drive simulator's recorded runs
  (:mod:`.validation`; two-node thermal truth, its own converter and loops, the ADC
  clock locked to the mains);
- ``gem``: gym-electric-motor's motor, converter and solver with this package's own
  control (:mod:`.gem_plant`; the true rise is 0 K throughout);
- ``point samples``: a thyristor drive whose gateway sends point samples at 1 kHz where
  the drive is configured for interval means (our own plant, locked to the mains: the
  independent runs are all interval means). The model cannot explain them; what counts is
  that the estimate stays in range and the samples are flagged.

Each run is estimated as a user gets it: the paper's motor (the runs' nominal
parameters), the default settings with the gateway's clip level, and no calibration,
for nothing in the data says the first run is cold (``dcmonitor serve`` with a drive
created with the defaults). ``declared cold`` is a drive created with the admin's word
that the motor is at ambient (``cold_at_creation``: ``Ra0`` from the first 300 s), and
``stated exact`` the nominal Ra0 with the uncertainty of a commissioned one (these runs'
nominal parameters are exact).

Scores (the issue's definitions): temperature RMS over the 1 s rows from 20 min to the
end (GEM: the whole run) against the truth's winding rise interpolated at the rows'
times; the largest |error| over the same rows; speed RMS of the relative error over the
rows where the true speed exceeds 10 rad/s; the share of those temperature rows with the
truth inside +-2 sd, and the median 2 sd where current flows (> 1 A); the mean normalised
innovation squared; numeric resets; the share of rows flagged implausible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from benchmarks.external import gem_plant, validation
from dcmonitor.estimation.calibration import CALIBRATED_RA0_RELATIVE_SD, calibrate_cold_start
from dcmonitor.estimation.estimator import DriveEstimator, InvalidSamplesError
from dcmonitor.estimation.results import Estimates
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import Converter, Gateway, PlantParameters
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S, PAPER_SPEED
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import simulate

FloatArray = NDArray[np.float64]

PRODUCT = "default (nominal Ra0, not calibrated)"
DECLARED = "declared cold, first-run calibration"
KNOWN = "nominal Ra0 stated exact (sd 0.5 %)"
METHODS = (PRODUCT, DECLARED, KNOWN)
LATE_S = 1200.0
RUNNING_RAD_S = 10.0
#: The gateways' clip level: +-25 A over 12 bits, less 1.5 codes.
CLIP_A = 25.0 - 1.5 * 50.0 / 4096.0
POINT_SAMPLE_S = 3600.0


@dataclass(frozen=True)
class Run:
    """Samples as a gateway sends them and the truth at 1 s (rise K, speed rad/s)."""

    name: str
    source: str
    t_s: FloatArray
    va_v: FloatArray
    ia_a: FloatArray
    truth_t_s: FloatArray
    truth_theta_k: FloatArray
    truth_omega_rad_s: FloatArray
    late_s: float = LATE_S  # temperature errors count from here


@dataclass(frozen=True)
class Score:
    """One method on one run (NaN where a figure has no rows)."""

    run: str
    source: str
    method: str
    speed_rms_pct: float
    temp_rms_k: float
    temp_max_k: float
    coverage: float
    two_sd_k: float
    nis_mean: float
    resets: int
    flagged: float
    note: str = ""


def _estimate(run: Run, motor: MotorParameters, settings: EstimatorSettings
              ) -> tuple[Estimates, int]:  # fmt: skip
    est = DriveEstimator(motor, settings)
    rows = est.process(run.t_s, run.va_v, run.ia_a, every_s=1.0)
    return rows, est.counters.numeric_resets


def score(run: Run, method: str, rows: Estimates, resets: int, note: str = "") -> Score:
    """The figures of ``rows`` (1 s rows) against the run's truth."""
    t = rows.t_s
    theta = np.interp(t, run.truth_t_s, run.truth_theta_k)
    omega = np.interp(t, run.truth_t_s, run.truth_omega_rad_s)
    err = rows.theta_k - theta
    late = t >= run.late_s
    running = omega > RUNNING_RAD_S
    rel = rows.omega_rad_s[running] / omega[running] - 1.0
    sd = rows.temperature_sd_k
    flowing = late & (rows.ia_rms_a > 1.0)
    nis = rows.nis_mean[np.isfinite(rows.nis_mean)]

    def rms(a: FloatArray) -> float:
        return float(np.sqrt(np.mean(a**2))) if a.size else math.nan

    return Score(
        run.name, run.source, method,
        speed_rms_pct=100.0 * rms(rel),
        temp_rms_k=rms(err[late]),
        temp_max_k=float(np.max(np.abs(err[late]))) if late.any() else math.nan,
        coverage=float(np.mean(np.abs(err[late]) <= 2.0 * sd[late])) if late.any() else math.nan,
        two_sd_k=float(np.median(2.0 * sd[flowing])) if flowing.any() else math.nan,
        nis_mean=float(np.mean(nis)) if nis.size else math.nan,
        resets=resets,
        flagged=float(np.mean(rows.flagged_fraction[late])) if late.any() else math.nan,
        note=note,
    )  # fmt: skip


def evaluate(run: Run) -> list[Score]:
    """Every method on ``run``."""
    motor = MotorParameters()
    settings = EstimatorSettings(current_clip_a=CLIP_A)
    out = []
    try:
        cal = calibrate_cold_start(motor, settings, run.t_s, run.va_v, run.ia_a)
        product_motor = cal.motor
        product = settings.model_copy(update={"ra0_relative_sd": cal.ra0_relative_sd})
        note = f"Ra0 x {cal.ratio:.4f} +-{cal.ra0_relative_sd:.1%}"
    except InvalidSamplesError as e:  # refused: the nominal Ra0 stays, as in the service
        product_motor, product, note = motor, settings, f"calibration refused: {e}"
    rows, resets = _estimate(run, motor, settings)
    out.append(score(run, PRODUCT, rows, resets))
    rows, resets = _estimate(run, product_motor, product)
    out.append(score(run, DECLARED, rows, resets, note))
    # Every run here has the nominal parameters exactly: told so, as a commissioned drive
    # is, the sd loses the datasheet's 5 % and shows what the filter itself is sure of.
    known = settings.model_copy(update={"ra0_relative_sd": CALIBRATED_RA0_RELATIVE_SD})
    rows, resets = _estimate(run, motor, known)
    out.append(score(run, KNOWN, rows, resets))
    return out


def validation_run(name: str, duration_s: float | None = None) -> Run:
    r = validation.load(name, duration_s)
    tr = r.truth
    return Run(name, "validation", r.t_s, r.va_v, r.ia_a, tr.t_s, tr.theta_winding_k,
               tr.omega_rad_s)  # fmt: skip


def gem(converter: gem_plant.Converter, load_steps: bool, duration_s: float = 250.0,
        cache_dir: Path | None = None) -> Run:  # fmt: skip
    """A GEM run; its truth at 1 s from the 1 kHz stamps. Temperature errors count from
    the start (the true rise is 0 K throughout)."""
    g = gem_plant.gem_run(converter, load_steps, duration_s, cache_dir=cache_dir)
    every = np.arange(999, g.t_s.size, 1000)
    name = f"gem {converter}{', load steps' if load_steps else ''}"
    return Run(name, "gem", g.t_s, g.va_v, g.ia_a, g.t_s[every], g.theta_k[every],
               g.omega_rad_s[every], late_s=0.0)  # fmt: skip


def point_sample_run(duration_s: float = POINT_SAMPLE_S, seed: int = 1) -> Run:
    """Our thyristor plant (150 mH choke, cold start at full load) sampled by a gateway
    that sends point samples at 1 kHz, its clock locked to the mains like the
    independent runs'."""
    plant = PlantParameters(
        converter=Converter(choke_h=0.15),
        gateway=Gateway(sample_semantics="instantaneous", clock_error_ppm=0.0),
    )
    segments = [Segment(0.0, speed_ref_rad_s=PAPER_SPEED, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    sim = simulate(plant, segments, duration_s, 1000.0, seed=seed)
    return Run("point samples, 150 mH, 1 kHz", "point samples", sim.t, sim.va, sim.ia,
               sim.truth_column("t"), sim.truth_column("theta_w"),
               sim.truth_column("omega"))  # fmt: skip


def _f(v: float, digits: int) -> str:
    return "—" if math.isnan(v) else f"{v:.{digits}f}"


def table(scores: list[Score]) -> str:
    """A markdown table, a row per run and method."""
    lines = [
        "| plant | method | speed RMS % | temp. RMS K | max abs error K | truth within +-2 sd "
        "| median 2 sd K | mean NIS | resets | flagged | note |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in scores:
        lines.append(
            f"| {s.source}: {s.run} | {s.method} | {_f(s.speed_rms_pct, 2)} | "
            f"{_f(s.temp_rms_k, 2)} | {_f(s.temp_max_k, 1)} | {_f(100 * s.coverage, 0)} % | "
            f"{_f(s.two_sd_k, 1)} | {_f(s.nis_mean, 2)} | {s.resets} | "
            f"{_f(100 * s.flagged, 0)} % | {s.note} |"
        )
    return "\n".join(lines)
