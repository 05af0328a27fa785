"""The accuracy study on the plant family: estimators and baselines on plants not built for them.

Each member of :mod:`dcmonitor.simulation.family` (a randomised plant and a
duty) is simulated at ``fs_hz`` with the gateway's ADC chain; every method
gets the nominal motor only. The product's method is what a new drive with
the defaults gets: the default EKF on the nominal ``Ra0`` (known as a
datasheet's, 5 %), for nothing in the data says the member's first run is
cold; the others show what each step earns:

- ``declared cold at install``: the same after the cold-start calibration of
  ``Ra0`` on the member's own first 300 s of running, as the service does for
  a drive created with ``cold_at_creation`` (the admin's word). On the
  hot-start duty that word is wrong: the calibration reads the warm winding
  as resistance, refused only beyond 3 sd of the datasheet's 5 %;
- ``previous default``: the 4-state filter (no inductance state, Q_theta
  1e-4 K^2/s), calibrated the same way;
- ``EMF speed``: the drive's EMF feedback with the cold nominal ``Ra0``;
- ``I^2t on RMS current``: the nominal single-node thermal model open loop
  from ambient, fed with the 1 s RMS of the samples (the best an open-loop
  model can do with the same data).

Errors: temperature RMS after 20 min (K), speed RMS while running after the
first minute (%), and for the filters the share of seconds after 20 min with
the truth inside +-2 sd and the median 2 sd while current flows (K); for the
ventilation failure, the error 10 min after the fault (K).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from benchmarks import baselines
from dcmonitor.estimation.calibration import calibrate_cold_start
from dcmonitor.estimation.cooling import CoolingMonitor
from dcmonitor.estimation.estimator import DriveEstimator, InvalidSamplesError
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation import family
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S, PAPER_SPEED
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import Simulation, simulate

FloatArray = NDArray[np.float64]

PRODUCT = "EKF (default: nominal Ra0, nothing says the motor was cold)"
DECLARED = "EKF, declared cold at install (first-run calibration)"
PREVIOUS = "previous default (4-state, Q_theta 1e-4), declared cold"
EMF = "EMF speed"
I2T = "I^2t on RMS current"
FILTERS = (PRODUCT, DECLARED, PREVIOUS)
COMMISSIONING_S = 360.0
LATE_S = 1200.0  # errors count after 20 min


@dataclass
class MemberResult:
    """One member's errors per method (NaN where a method has no such output)."""

    name: str
    duty: str
    seed: int
    temp_rms_k: dict[str, float] = field(default_factory=dict)
    speed_rms_pct: dict[str, float] = field(default_factory=dict)
    coverage: dict[str, float] = field(default_factory=dict)
    two_sd_k: dict[str, float] = field(default_factory=dict)
    fault_err_k: dict[str, float] = field(default_factory=dict)
    calibration_error_pct: float = math.nan
    la_ratio_error_pct: float = math.nan
    #: First cooling alarm, s after the fault (or after the start on a healthy run); NaN: none.
    cooling_alarm_s: float = math.nan
    converter: str = "thyristor"
    #: Numeric resets of every filter on the run (any fails the study).
    resets: int = 0


def _settings(sim_clip_a: float, **update: object) -> EstimatorSettings:
    return EstimatorSettings(current_clip_a=sim_clip_a, **update)  # type: ignore[arg-type]


def _clip_a(plant_gateway_range_a: float, bits: int) -> float:
    step = 2.0 * plant_gateway_range_a / 2.0**bits
    return plant_gateway_range_a - 1.5 * step


def first_run_calibration(sim: Simulation, settings: EstimatorSettings
                          ) -> tuple[MotorParameters, EstimatorSettings, bool]:  # fmt: skip
    """The service's calibration on the run's first 300 s: (motor, settings, applied); the
    settings' ``ra0_relative_sd`` is the prior's before and the calibration's after."""
    try:
        cal = calibrate_cold_start(family.NOMINAL, settings, sim.t, sim.va, sim.ia)
    except InvalidSamplesError:  # refused (or too little running): the nominal Ra0 stays
        return family.NOMINAL, settings, False
    return cal.motor, settings.model_copy(update={"ra0_relative_sd": cal.ra0_relative_sd}), True


def commissioned_calibration(seed: int, fs_hz: float, settings: EstimatorSettings
                             ) -> tuple[MotorParameters, EstimatorSettings, bool]:  # fmt: skip
    """The calibration on a separate cold run of the plant (6 min of full load, its own
    noise) before the duty: a drive commissioned cold, then run (``--commissioned``)."""
    segs = [Segment(0.0, speed_ref_rad_s=PAPER_SPEED, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    cold = simulate(family.plant(seed), segs, COMMISSIONING_S, fs_hz, seed=seed + 10_000)
    return first_run_calibration(cold, settings)


def simulate_member(member: family.Member, fs_hz: float,
                    duration_s: float | None = None) -> Simulation:  # fmt: skip
    duration = member.duty.duration_s if duration_s is None else duration_s
    return simulate(member.plant_for_run(), member.segments(), duration, fs_hz,
                    seed=member.seed, initial_rise_k=member.duty.initial_rise_k)  # fmt: skip


def evaluate(member: family.Member, fs_hz: float, duration_s: float | None = None,
             commissioned: bool = False) -> MemberResult:  # fmt: skip
    """Simulate ``member`` (for its duty's duration unless ``duration_s``) and run every
    method; ``commissioned``: calibrate on a separate cold run, not the member's own."""
    gw = member.plant.gateway
    clip = _clip_a(gw.current_range_a, gw.adc_bits)
    # The nominal Ra0 is known as a datasheet's (the default 5 %; the family spreads +-8 %,
    # 4.6 % as a standard uncertainty); a calibration narrows that.
    product = _settings(clip)
    sim = simulate_member(member, fs_hz, duration_s)
    if commissioned:
        calibrated, product, applied = commissioned_calibration(member.seed, fs_hz, product)
    else:
        calibrated, product, applied = first_run_calibration(sim, product)
    previous = _settings(clip, states=4, q_temperature_k2_per_s=1e-4,
                         ra0_relative_sd=product.ra0_relative_sd)  # fmt: skip
    tr_t = sim.truth_column("t")
    n = tr_t.size
    omega = sim.truth_column("omega")
    theta = sim.truth_column("theta_w")
    i_rms = sim.truth_column("ia_rms")
    late = tr_t > LATE_S
    run = (tr_t > 60.0) & (omega > 5.0)
    res = MemberResult(member.name, member.duty_name, member.seed,
                       converter=member.plant.converter.kind)  # fmt: skip
    true_ra0 = member.plant.motor.Ra0
    res.calibration_error_pct = 100.0 * (calibrated.Ra0 / true_ra0 - 1.0)

    def speed_err(est: FloatArray) -> float:
        rel = est[run] / omega[run] - 1.0
        return 100.0 * float(np.sqrt(np.mean(rel**2))) if run.any() else math.nan

    def temp_err(est: FloatArray) -> FloatArray:
        return est - theta

    fault_k = None
    if member.duty.fault is not None:
        fault_k = int(np.searchsorted(tr_t, member.duty.fault.start_s + 600.0))
    cases = ((PRODUCT, family.NOMINAL, _settings(clip)), (DECLARED, calibrated, product),
             (PREVIOUS, calibrated, previous))  # fmt: skip
    for label, motor, settings in cases:
        est = DriveEstimator(motor, settings)
        rows = est.process(sim.t, sim.va, sim.ia, every_s=1.0)
        res.resets += est.counters.numeric_resets
        th, w, sd = rows.theta_k[:n], rows.omega_rad_s[:n], rows.temperature_sd_k[:n]
        err = temp_err(th)
        res.temp_rms_k[label] = float(np.sqrt(np.mean(err[late] ** 2)))
        res.speed_rms_pct[label] = speed_err(w)
        res.coverage[label] = float(np.mean(np.abs(err[late]) <= 2.0 * sd[late]))
        flowing = late & (i_rms > 1.0)
        res.two_sd_k[label] = float(np.median(2.0 * sd[flowing])) if flowing.any() else math.nan
        if fault_k is not None:
            res.fault_err_k[label] = float(err[fault_k])
        if label == PRODUCT:
            lam = float(rows.inductance_ratio[n - 1])
            res.la_ratio_error_pct = 100.0 * (lam * member.plant.motor.La / family.NOMINAL.La - 1)
            statuses = CoolingMonitor(motor).update(rows)
            since = next((st.since_s for st in statuses if st.alarm), None)
            if since is not None:
                fault = member.duty.fault
                res.cooling_alarm_s = since - (fault.start_s if fault is not None else 0.0)
    per_s = int(round(fs_hz))
    ends = np.arange(per_s - 1, n * per_s, per_s)
    speed = baselines.emf_speed(sim.va, sim.ia, fs_hz, family.NOMINAL)
    res.speed_rms_pct[EMF] = speed_err(speed[ends])
    rise = baselines.i2t_rise(sim.ia, speed, fs_hz, family.NOMINAL, rms=True)[ends]
    res.temp_rms_k[I2T] = float(np.sqrt(np.mean(temp_err(rise)[late] ** 2)))
    if fault_k is not None:
        res.fault_err_k[I2T] = float(temp_err(rise)[fault_k])
    return res


def _stat(values: list[float]) -> tuple[float, float]:
    a = np.array([v for v in values if not math.isnan(v)])
    if a.size == 0:
        return math.nan, math.nan
    return float(np.median(a)), float(np.percentile(a, 95))


def _f(v: float, digits: int = 2) -> str:
    return "—" if math.isnan(v) else f"{v:.{digits}f}"


def _duty_table(
    title: str,
    results: list[MemberResult],
    duties: list[str],
    methods: tuple[str, ...],
    value: Callable[[MemberResult, str], float],
    digits: int,
    count: bool,
) -> list[str]:
    """A markdown table: a row per duty, ``median / p95`` of ``value`` per method."""
    head = "| duty | plants | " if count else "| duty | "
    lines = [title, "", head + " | ".join(methods) + " |",
             "|---|" + ("---|" if count else "") + "---|" * len(methods)]  # fmt: skip
    for d in duties:
        rs = [r for r in results if r.duty == d]
        cells = []
        for m in methods:
            med, p95 = _stat([value(r, m) for r in rs])
            cells.append(f"{_f(med, digits)} / {_f(p95, digits)}")
        lead = f"| {d} | {len(rs)} | " if count else f"| {d} | "
        lines.append(lead + " | ".join(cells) + " |")
    return lines


def table(results: list[MemberResult]) -> str:
    """Per duty: median and 95th percentile of every method's errors, and the filters' sd."""
    duties = [d for d in family.DUTIES if any(r.duty == d for r in results)]
    lines = _duty_table(
        "Temperature RMS after 20 min, K: median / p95 over the duty's plants",
        results,
        duties,
        (*FILTERS, I2T),
        lambda r, m: r.temp_rms_k.get(m, math.nan),
        1,
        True,
    )
    lines += [""] + _duty_table(
        "Speed RMS while running, %: median / p95",
        results, duties, (PRODUCT, DECLARED, EMF),
        lambda r, m: r.speed_rms_pct.get(m, math.nan), 2, False)  # fmt: skip
    for m in (PRODUCT, DECLARED):
        lines += [
            "",
            f"{m}: calibration of the uncertainty after 20 min",
            "",
            "| duty | truth within +-2 sd (median / worst plant) | 2 sd while current flows, "
            "K (median / p95) |",
            "|---|---|---|",
        ]
        for d in duties:
            rs = [r for r in results if r.duty == d]
            cov = [r.coverage[m] for r in rs]
            sd_med, sd_p95 = _stat([r.two_sd_k[m] for r in rs])
            lines.append(f"| {d} | {np.median(cov):.0%} / {min(cov):.0%} | {_f(sd_med, 1)} / "
                         f"{_f(sd_p95, 1)} |")  # fmt: skip
        all_cov = [r.coverage[m] for r in results]
        lines.append(f"| all | {np.mean(all_cov):.0%} of all seconds (mean over plants) | |")
    faults = [r for r in results if r.fault_err_k]
    if faults:
        lines += ["", "Ventilation failure: error 10 min after the fault, K (each plant)", ""]
        for m in (PRODUCT, PREVIOUS, I2T):
            vals = " ".join(f"{r.fault_err_k[m]:+.1f}" for r in faults)
            lines.append(f"- {m}: {vals}")
    lines += ["", "Cooling alarm", ""]
    if faults:
        mins = [r.cooling_alarm_s / 60.0 for r in faults]
        lines.append("- ventilation failure, minutes from the fault to the alarm: "
                     + " ".join("none" if math.isnan(v) else f"{v:.0f}" for v in mins))  # fmt: skip
    healthy = [r for r in results if not r.fault_err_k]
    false = [r.name for r in healthy if not math.isnan(r.cooling_alarm_s)]
    lines.append(f"- false alarms on {len(healthy)} healthy runs: {len(false)}"
                 + (f" ({', '.join(false)})" if false else ""))  # fmt: skip
    lines += ["", f"{PRODUCT} by converter: temperature RMS after 20 min, K, median / p95", "",
              "| converter | runs | temperature | speed % |", "|---|---|---|---|"]  # fmt: skip
    for kind in ("thyristor", "chopper"):
        rs = [r for r in results if r.converter == kind]
        if rs:
            tm, tp = _stat([r.temp_rms_k[PRODUCT] for r in rs])
            sm, sp = _stat([r.speed_rms_pct[PRODUCT] for r in rs])
            lines.append(f"| {kind} | {len(rs)} | {_f(tm, 1)} / {_f(tp, 1)} | "
                         f"{_f(sm)} / {_f(sp)} |")  # fmt: skip
    cal = [abs(r.calibration_error_pct) for r in results]
    la = [abs(r.la_ratio_error_pct) for r in results]
    lines += [
        "",
        f"Cold-start calibration of Ra0: |error| median {np.median(cal):.2f} %, max "
        f"{max(cal):.2f} %; inductance ratio at the end: |error| median {np.median(la):.1f} %, "
        f"max {max(la):.1f} % (a discrete-time La, biased a few % by the 1 ms step).",
    ]
    return "\n".join(lines)


def warm_table(results: list[MemberResult]) -> str:
    """The warm-install duty per start rise: temperature RMS after 20 min (K) and the
    truth within +-2 sd, for the default (not calibrated) and for a drive wrongly declared
    cold at install (its first run calibrates, warm)."""
    rises = sorted({r.duty for r in results}, key=lambda d: float(d.split("-")[-1][:-1]))
    lines = [
        "Warm install: temperature RMS after 20 min, K (median / worst plant), and the truth "
        "within +-2 sd (median)",
        "",
        f"| start rise | plants | {PRODUCT} | within 2 sd | {DECLARED} | within 2 sd | "
        "calibration error, % (median) |",
        "|---|---|---|---|---|---|---|",
    ]
    for d in rises:
        rs = [r for r in results if r.duty == d]
        cells = [f"| {d.split('-')[-1]} | {len(rs)} |"]
        for m in (PRODUCT, DECLARED):
            t = [r.temp_rms_k[m] for r in rs]
            cov = [r.coverage[m] for r in rs]
            cells.append(f" {np.median(t):.1f} / {max(t):.1f} | {np.median(cov):.0%} |")
        cal = [r.calibration_error_pct for r in rs]
        cells.append(f" {np.median(cal):+.1f} |")
        lines.append("".join(cells))
    return "\n".join(lines)
