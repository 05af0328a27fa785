"""`make accuracy`: the estimator on the held-out plant family, then on plants nobody here wrote.

``python -m benchmarks.accuracy`` runs the held-out half of the plant family
(:mod:`benchmarks.family_study`) at 1 kHz in parallel worker processes and
prints its table; then the external plants (:mod:`benchmarks.external.study`:
the independent simulator's runs from ``$DCMONITOR_VALIDATION_DIR``,
gym-electric-motor, a point-sample gateway) as their own table. ``--quick`` a
small family for a first look, ``--split tuning`` the half the defaults were
tuned on, ``--fs 2000`` a faster gateway, ``--external only|without`` the
external rows alone or not, ``--scenarios`` also the named scenarios below.

Named scenarios: samples come from the thyristor drive simulator (1 kHz interval means,
gateway noise, 12-bit, clipping); each EKF runs through ``dcmonitor.replay``,
the engine of ``dcmonitor replay`` (only the CSV parsing is skipped).
Speed error: RMS of the relative error while running (> 5 rad/s), after the
first minute. Temperature error: RMS and max of the winding rise error after
20 min. Writes out/accuracy/table.md and out/accuracy/report.html (plotly,
bundled plotly.js, works offline).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from benchmarks import baselines, family_study, report
from benchmarks.external import study as external
from benchmarks.external import validation
from dcmonitor.estimation.calibration import calibrate_cold_start
from dcmonitor.estimation.settings import PAPER_SAMPLE_INTERVAL_S, PAPER_TUNING, EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.replay import replay
from dcmonitor.simulation import family
from dcmonitor.simulation.runner import run_scenario, scenario
from dcmonitor.simulation.scenarios import SCENARIOS
from dcmonitor.simulation.simulator import Simulation

FloatArray = NDArray[np.float64]
ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out" / "accuracy"
FS_HZ = 1000.0

EKF_METHODS: dict[str, EstimatorSettings] = {
    "paper EKF (3-state, Euler, ZOH)": EstimatorSettings(**PAPER_TUNING, discretisation="zoh"),
    "3-state, CN, paper tuning": EstimatorSettings(**PAPER_TUNING),
    "4-state, CN, paper tuning": EstimatorSettings(
        **{**PAPER_TUNING, "states": 4}, q_load_torque_nm2_per_s=1.0
    ),
    "default: 4-state, CN, tuned": EstimatorSettings(),
}
CALIBRATED = "default + cold-start Ra0 calibration"
EMF = "EMF speed, cold Ra0, low-pass"
I2T = "I^2t model on mean current"
I2T_RMS = "I^2t model on RMS current"
DIVERGED_K = 100.0  # beyond this a temperature estimate has run away (see the kernel's guard)


@dataclass
class Track:
    """One method's per-second estimates (NaN where the method has none)."""

    omega: FloatArray
    theta: FloatArray


@dataclass
class Result:
    scenario: str
    truth_t: FloatArray
    truth_omega: FloatArray
    truth_theta: FloatArray
    tracks: dict[str, Track] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def errors(self, method: str) -> tuple[float, float, float, float]:
        """Speed RMS %, temperature RMS and max K after 20 min, temperature max K after 1 min.

        NaN where the method does not estimate the quantity.
        """
        tr = self.tracks[method]
        run = (self.truth_t > 60.0) & (self.truth_omega > 5.0)
        rel = tr.omega[run] / self.truth_omega[run] - 1.0
        speed = 100.0 * float(np.sqrt(np.mean(rel**2))) if run.any() else math.nan
        err = tr.theta - self.truth_theta
        late = err[self.truth_t > 1200.0]
        early = err[self.truth_t > 60.0]
        if late.size == 0 or np.all(np.isnan(late)):
            return speed, math.nan, math.nan, math.nan
        return (speed, float(np.sqrt(np.mean(late**2))), float(np.max(np.abs(late))),
                float(np.max(np.abs(early))))  # fmt: skip


def _settings_for(sim_name: str, base: EstimatorSettings) -> EstimatorSettings:
    gw = scenario(sim_name).plant.gateway
    step = 2.0 * gw.current_range_a / 2.0**gw.adc_bits
    return base.model_copy(update={"current_clip_a": gw.current_range_a - 1.5 * step})


def _ekf(sim: Simulation, motor: MotorParameters, settings: EstimatorSettings) -> Track:
    res = replay(sim.t, sim.va, sim.ia, motor=motor, settings=settings, every_s=1.0)
    return Track(res.columns["omega"], res.columns["theta"])


def evaluate(name: str, sim: Simulation) -> Result:
    sc = scenario(name)
    motor = sc.configured_motor or sc.plant.motor
    n = sim.truth.shape[0]
    res = Result(name, sim.truth_column("t"), sim.truth_column("omega"),
                 sim.truth_column("theta_w"))  # fmt: skip
    for label, settings in EKF_METHODS.items():
        track = _ekf(sim, motor, _settings_for(name, settings))
        res.tracks[label] = Track(track.omega[:n], track.theta[:n])
    if sc.cold_start:
        settings = _settings_for(name, EstimatorSettings())
        cal = calibrate_cold_start(motor, settings, sim.t, sim.va, sim.ia)
        track = _ekf(sim, cal.motor, settings)
        res.tracks[CALIBRATED] = Track(track.omega[:n], track.theta[:n])
        res.notes.append(f"cold-start calibration: Ra0 x {cal.ratio:.4f} from {cal.rows_used} s")
    per_s = int(FS_HZ)
    ends = np.arange(per_s - 1, n * per_s, per_s)
    speed = baselines.emf_speed(sim.va, sim.ia, FS_HZ, motor)
    res.tracks[EMF] = Track(speed[ends], np.full(n, np.nan))
    for label, rms in ((I2T, False), (I2T_RMS, True)):
        rise = baselines.i2t_rise(sim.ia, speed, FS_HZ, motor, rms=rms)
        res.tracks[label] = Track(np.full(n, np.nan), rise[ends])
    return res


def sensitivity(sim: Simulation) -> dict[str, Track]:
    """The paper's Figs. 9-12: Q11, Q22, P11 and P22 varied on the heating run."""
    per_sample = 1.0 / PAPER_SAMPLE_INTERVAL_S
    variants = {
        # Relative to the default; the paper's own per-sample figures in the labels.
        "Q11 = 1e-2": {"q_speed_rad2_per_s3": 1e-2 * per_sample},
        "Q11 = 1e-3 (default)": {},
        "Q11 = 1e-4": {"q_speed_rad2_per_s3": 1e-4 * per_sample},
        "Q22 = 1e-6 (paper)": {"q_temperature_k2_per_s": 1e-6 * per_sample},
        "Q22 = 1e-3": {"q_temperature_k2_per_s": 1e-3 * per_sample},
        "Q22 = 1e-7 (default)": {},
        "Q22 = 1e-8": {"q_temperature_k2_per_s": 1e-8 * per_sample},
        "P11 = 1": {"p0_speed_rad2_per_s2": 1.0},
        "P11 = 10 (default)": {},
        "P11 = 20": {"p0_speed_rad2_per_s2": 20.0},
        "P22 = 2": {"p0_temperature_k2": 2.0},
        "P22 = 100 (default)": {},
    }
    motor = scenario("paper-heating").plant.motor
    out = {}
    for label, update in variants.items():
        settings = _settings_for("paper-heating", EstimatorSettings().model_copy(update=update))
        out[label] = _ekf(sim, motor, settings)
    return out


def table(results: list[Result]) -> str:
    lines = ["| scenario | method | speed RMS % | temp. RMS K | temp. max K | max K after 1 min |",
             "|---|---|---|---|---|---|"]  # fmt: skip

    def fmt(v: float, digits: int) -> str:
        if math.isnan(v):
            return "—"
        return "diverged" if digits == 1 and v > DIVERGED_K else f"{v:.{digits}f}"

    for r in results:
        for m in r.tracks:
            s, t_rms, t_max, t_early = r.errors(m)
            lines.append(f"| {r.scenario} | {m} | {fmt(s, 2)} | {fmt(t_rms, 1)} | {fmt(t_max, 1)} "
                         f"| {fmt(t_early, 1)} |")  # fmt: skip
    return "\n".join(lines)


def scenario_study() -> None:
    """The named scenarios (our own plant, the paper's runs) with Figs. 5-12 as a report."""
    OUT.mkdir(parents=True, exist_ok=True)
    results: list[Result] = []
    sims: dict[str, Simulation] = {}
    t_all = time.perf_counter()
    for name in SCENARIOS:
        t0 = time.perf_counter()
        sim = run_scenario(name, FS_HZ, seed=1)
        t_sim = time.perf_counter() - t0
        results.append(evaluate(name, sim))
        if name in ("paper-heating", "paper-cycle", "cooling-at-rest"):
            sims[name] = sim
        print(f"{name}: {sim.t.size:,} samples, simulated in {t_sim:.1f} s, "
              f"evaluated in {time.perf_counter() - t0 - t_sim:.1f} s", flush=True)  # fmt: skip
    sens = sensitivity(sims["paper-heating"])
    text = table(results)
    notes = [f"{r.scenario}: {n}" for r in results for n in r.notes]
    text += "\n\n" + "\n".join(notes) if notes else ""
    print()
    print(text)
    (OUT / "table.md").write_text(text + "\n")
    report.write(OUT / "report.html", results, sens)
    print(f"\nwrote {OUT / 'table.md'} and {OUT / 'report.html'} "
          f"in {time.perf_counter() - t_all:.0f} s")  # fmt: skip


def _evaluate(args: tuple[int, str, float, bool]) -> family_study.MemberResult:
    seed, duty, fs_hz, commissioned = args  # a member's duty schedule is a closure: not picklable
    return family_study.evaluate(family.member(seed, duty), fs_hz, commissioned=commissioned)


def _evaluate_warm(args: tuple[int, float, float]) -> family_study.MemberResult:
    seed, rise_k, fs_hz = args
    return family_study.evaluate(family.warm_install(seed, rise_k), fs_hz)


#: Plants of the split the warm-install duty runs on (each at every start rise).
WARM_PLANTS = 4


def warm_install_main(split: family.Split, fs_hz: float, workers: int) -> int:
    """The warm-install duty: ``WARM_PLANTS`` plants of ``split``, each registered at every
    rise of ``family.WARM_INSTALL_RISES_K``; the table per start rise."""
    seeds = sorted({m.seed for m in family.members() if m.split == split})[:WARM_PLANTS]
    jobs = [(s, r, fs_hz) for r in family.WARM_INSTALL_RISES_K for s in seeds]
    t0 = time.perf_counter()
    print(f"\n{len(jobs)} warm-install runs (plants {seeds}) on {workers} workers", flush=True)
    with ProcessPoolExecutor(workers) as pool:
        results = list(pool.map(_evaluate_warm, jobs))
    text = family_study.warm_table(results)
    resets = sum(r.resets for r in results)
    text += f"\n\nNumeric resets: {resets}\n\n{len(jobs)} runs, {time.perf_counter() - t0:.0f} s"
    print(text)
    (OUT / f"warm-install-{split}.md").write_text(text + "\n")
    return resets


def family_main(split: family.Split, fs_hz: float, quick: bool, workers: int,
                commissioned: bool = False) -> int:  # fmt: skip
    """The plant family's ``split`` at ``fs_hz``: every member in a pool of ``workers``."""
    OUT.mkdir(parents=True, exist_ok=True)
    members = [m for m in family.members() if m.split == split]
    if quick:  # two plants per duty
        members = [m for d in family.DUTIES for m in [x for x in members if x.duty_name == d][:2]]
    t0 = time.perf_counter()
    print(f"{len(members)} runs of the {split} family at {fs_hz:g} Hz on {workers} workers",
          flush=True)  # fmt: skip
    with ProcessPoolExecutor(workers) as pool:
        results = []
        for r in pool.map(_evaluate, [(m.seed, m.duty_name, fs_hz, commissioned) for m in members]):
            p, d = family_study.PRODUCT, family_study.DECLARED
            print(f"  {r.name}: {r.temp_rms_k[p]:.2f} K, {r.speed_rms_pct[p]:.2f} %, within "
                  f"2 sd {r.coverage[p]:.0%}; declared cold {r.temp_rms_k[d]:.2f} K, "
                  f"{r.speed_rms_pct[d]:.2f} %, within 2 sd {r.coverage[d]:.0%}, Ra0 "
                  f"calibrated {r.calibration_error_pct:+.1f} %", flush=True)  # fmt: skip
            results.append(r)
    text = family_study.table(results)
    resets = sum(r.resets for r in results)
    text += f"\n\nNumeric resets: {resets}" + (
        " (" + ", ".join(f"{r.name} {r.resets}" for r in results if r.resets) + ")"
        if resets
        else ""
    )
    text += f"\n\n{len(members)} runs, {time.perf_counter() - t0:.0f} s"
    print()
    print(text)
    name = (f"family-{split}-{int(fs_hz)}hz{'-quick' if quick else ''}"
            f"{'-commissioned' if commissioned else ''}.md")  # fmt: skip
    (OUT / name).write_text(text + "\n")
    print(f"\nwrote {OUT / name}")
    return resets


#: The external runs: every validation run, GEM with the switching converter with and
#: without load steps and the averaged one with them, and the point-sample gateway.
ExternalJob = tuple[str, ...]


def external_jobs() -> list[ExternalJob]:
    jobs: list[ExternalJob] = [("validation", name) for name in validation.names()]
    jobs += [("gem", "switching", "load steps"), ("gem", "switching", ""),
             ("gem", "averaged", "load steps"), ("point samples",)]  # fmt: skip
    return jobs


def _external(job: ExternalJob) -> list[external.Score]:
    if job[0] == "validation":
        run = external.validation_run(job[1])
    elif job[0] == "gem":
        run = external.gem(job[1], bool(job[2]), cache_dir=ROOT / "out" / "external")  # type: ignore[arg-type]
    else:
        run = external.point_sample_run()
    return external.evaluate(run)


def external_main(workers: int) -> int:
    """The plants nobody here wrote (:mod:`benchmarks.external.study`), their own table."""
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = external_jobs()  # a missing validation folder stops here, saying where it looked
    print(f"{len(jobs)} external runs on {workers} workers (GEM runs cached in out/external)",
          flush=True)  # fmt: skip
    with ProcessPoolExecutor(workers) as pool:
        scores = [s for batch in pool.map(_external, jobs) for s in batch]
    text = external.table(scores) + f"\n\n{len(jobs)} runs, {time.perf_counter() - t0:.0f} s"
    print()
    print(text)
    (OUT / "external.md").write_text(text + "\n")
    print(f"\nwrote {OUT / 'external.md'}")
    return sum(s.resets for s in scores)


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.accuracy", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="two plants per duty")
    ap.add_argument("--split", choices=["held-out", "tuning"], default="held-out")
    ap.add_argument("--fs", type=float, default=FS_HZ, help="gateway sample rate, Hz")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--scenarios", action="store_true", help="also the named scenarios")
    ap.add_argument("--commissioned", action="store_true",
                    help="calibrate Ra0 on a separate cold run of each plant, not on the "
                    "member's own first 300 s")  # fmt: skip
    ap.add_argument("--external", choices=["with", "only", "without"], default="with",
                    help="the external plants (validation runs, gym-electric-motor, point "
                    "samples) after the family, alone, or not")  # fmt: skip
    args = ap.parse_args()
    resets = 0
    if args.external != "only":
        resets += family_main(args.split, args.fs, args.quick, args.workers, args.commissioned)
        resets += warm_install_main(args.split, args.fs, args.workers)
    if args.external != "without":
        resets += external_main(args.workers)
    if args.scenarios:
        scenario_study()
    if resets:  # a filter that undid a step on a family or external run fails the study
        raise SystemExit(f"FAILED: {resets} numeric resets on the family and external runs")


if __name__ == "__main__":
    main()
