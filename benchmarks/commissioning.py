"""`make commissioning`: the identifier on simulated tests of the plant family (issue 12).

For each plant: the standard tests of :mod:`dcmonitor.simulation.commissioning_tests`
(standstill steps, no-load run-up and coast-down with one tachometer
reading, a locked-rotor and a loaded heat run of ``HEAT_RUN_MIN`` each),
recorded through the plant's own converter and gateway, fitted in order by
:func:`dcmonitor.physics.commissioning.commission.commission` from the
nominal motor as prior. Errors are against the plant's true parameters
(``b``: its no-load friction; ``k0``, ``H``: its motor's single-node values,
whose steady state the two-node truth matches at full load). The identifier
was developed looking at plants of both halves; the table reports the
held-out half (``--split tuning`` the other, ``--quick`` six plants).

Then the estimator (product defaults) runs two duties of each plant
(``DUTIES``) with three motors: the plant's true parameters (``b`` its
friction: the load-torque state carries the load), the commissioned ones,
and the nameplate's priors (:data:`PAPER_PLATE`, the paper's rating made
consistent) with the service's first-run cold-start calibration of ``Ra0``.
Temperature RMS error after 20 min, and each plant's ratio to the true
parameters' error.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks import family_study
from dcmonitor.estimation.calibration import calibrate_cold_start
from dcmonitor.estimation.estimator import DriveEstimator, InvalidSamplesError
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.commissioning.commission import Recording, commission
from dcmonitor.physics.commissioning.fit import IdentificationRefused
from dcmonitor.physics.commissioning.heat_runs import HeatRun
from dcmonitor.physics.commissioning.nameplate import Nameplate, motor_from_priors, priors
from dcmonitor.physics.motor_file import MotorDocument
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation import commissioning_tests as ct
from dcmonitor.simulation import family

HEAT_RUN_MIN = 80.0
DUTIES = ("heating", "erratic")
MOTORS = ("true", "commissioned", "nameplate + cold start")
PAPER_PLATE = Nameplate(240.0, 10.4, 2085.0, 1.6)
N_PLANTS = 40
PARAMETERS = ("Ra0", "La", "ke", "J", "b", "k0", "kT", "k_ir", "H")
#: The issue's targets: median |error| within, %.
TARGETS = {"Ra0": 1.0, "La": 5.0, "ke": 1.0, "J": 10.0, "b": 20.0, "k0": 5.0, "H": 10.0}


def truth(seed: int) -> dict[str, float]:
    p = family.plant(seed)
    m = p.motor
    return {
        "Ra0": m.Ra0,
        "La": m.La,
        "ke": m.ke,
        "J": m.J,
        "b": p.motor_friction_nm_s,
        "k0": m.k0,
        "kT": m.kT,
        "k_ir": m.k_ir,
        "H": m.H,
    }


Result = tuple[int, str, dict[str, tuple[float, float]] | str, dict[str, dict[str, float]]]


def temperature_errors(
    seed: int, commissioned: MotorParameters, ra0_sd: float
) -> dict[str, dict[str, float]]:
    """{duty: {motor: temperature RMS error after 20 min, K}} (module doc)."""
    plant = family.plant(seed)
    true = plant.motor.model_copy(update={"b": plant.motor_friction_nm_s})
    gw = plant.gateway
    clip = family_study._clip_a(gw.current_range_a, gw.adc_bits)
    base = EstimatorSettings(current_clip_a=clip)
    out: dict[str, dict[str, float]] = {}
    for duty in DUTIES:
        member = family.member(seed, duty)
        sim = family_study.simulate_member(member, 1000.0)
        plate = motor_from_priors(priors(PAPER_PLATE))
        try:
            # The nameplate's Ra0 is stated to 25 %: the calibration may correct that much.
            prior_sd = base.model_copy(update={"ra0_relative_sd": 0.25})
            cal = calibrate_cold_start(plate, prior_sd, sim.t, sim.va, sim.ia)
            plate, plate_sd = cal.motor, cal.ra0_relative_sd
        except InvalidSamplesError:
            plate_sd = 0.25
        cases = {
            "true": (true, base.model_copy(update={"ra0_relative_sd": 0.0})),
            "commissioned": (commissioned, base.model_copy(update={"ra0_relative_sd": ra0_sd})),
            "nameplate + cold start": (
                plate,
                base.model_copy(update={"ra0_relative_sd": plate_sd}),
            ),
        }
        theta = sim.truth_column("theta_w")
        late = sim.truth_column("t") > family_study.LATE_S
        out[duty] = {}
        for name, (motor, settings) in cases.items():
            rows = DriveEstimator(motor, settings).process(sim.t, sim.va, sim.ia, every_s=1.0)
            err = rows.theta_k[: theta.size] - theta
            out[duty][name] = float(np.sqrt(np.mean(err[late] ** 2)))
    return out


def identify_plant(seed: int) -> Result:
    """(seed, converter, {parameter: (error %, 95 % half-width %)} or the refusal,
    {duty: {motor: temperature RMS K}})."""
    plant = family.plant(seed)
    still = ct.standstill(plant, seed)
    nl = ct.no_load(plant, seed)
    runs = []
    for kind in ("locked", "loaded"):
        r = ct.heat_run(plant, kind, HEAT_RUN_MIN * 60.0, seed)
        runs.append(
            HeatRun(
                kind,
                r.sim.t,
                r.sim.va,
                r.sim.ia,
                plant.ambient_c,
                locked=kind == "locked",
                temperature_c=None if kind == "locked" else r.temperature_c,
            )
        )
    try:
        out = commission(
            MotorDocument(motor=family.NOMINAL),
            standstill=Recording("standstill", still.sim.t, still.sim.va, still.sim.ia),
            no_load=Recording("no-load", nl.sim.t, nl.sim.va, nl.sim.ia, nl.speed_rad_s),
            heat_runs=runs,
            winding_c=plant.ambient_c,
        )
    except IdentificationRefused as e:
        return seed, plant.converter.kind, str(e), {}
    true = truth(seed)
    found: dict[str, tuple[float, float]] = {}
    for fit in out.fits:
        for name, e in fit.parameters.items():
            if name in true:
                found[name] = (100.0 * (e.value / true[name] - 1.0), 100.0 * e.ci95 / true[name])
    unc = out.document.uncertainty.get("Ra0")
    ra0_sd = max(unc.relative_sd if unc else 0.02, 0.002)
    return seed, plant.converter.kind, found, temperature_errors(seed, out.document.motor, ra0_sd)


def table(results: list[Result]) -> str:
    ok = [(s, k, r) for s, k, r, _ in results if not isinstance(r, str)]
    lines = [
        f"Commissioning on simulated tests: {len(ok)} of {len(results)} plants identified",
        "",
        "| parameter | median abs error | p95 abs error | max | target (median) | truth within "
        "the 95 % interval |",
        "|---|---|---|---|---|---|",
    ]
    for name in PARAMETERS:
        err = np.array([abs(r[name][0]) for _, _, r in ok if name in r])  # type: ignore[index]
        cover = np.mean([abs(r[name][0]) <= r[name][1] for _, _, r in ok if name in r])  # type: ignore[index]
        target = f"{TARGETS[name]:g} %" if name in TARGETS else "-"
        lines.append(
            f"| {name} | {np.median(err):.2f} % | {np.percentile(err, 95):.2f} % | "
            f"{err.max():.2f} % | {target} | {100 * cover:.0f} % |"
        )
    for seed, kind, r, _ in results:
        if isinstance(r, str):
            lines.append(f"\nplant {seed} ({kind}) refused: {r}")
    lines += [
        "",
        "Estimator temperature RMS error after 20 min (K), and its ratio to the "
        "true parameters' error per plant",
        "",
        "| duty | true: median / p95 | commissioned: median / p95 | ratio median / p95 | "
        "nameplate + cold start: median / p95 | ratio median / p95 |",
        "|---|---|---|---|---|---|",
    ]
    for duty in DUTIES:
        errs = {m: np.array([t[duty][m] for *_, t in results if t]) for m in MOTORS}
        cells = [f"{np.median(errs['true']):.2f} / {np.percentile(errs['true'], 95):.2f}"]
        for m in MOTORS[1:]:
            ratio = errs[m] / errs["true"]
            cells.append(f"{np.median(errs[m]):.2f} / {np.percentile(errs[m], 95):.2f}")
            cells.append(f"{np.median(ratio):.2f} / {np.percentile(ratio, 95):.2f}")
        lines.append(f"| {duty} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=["held-out", "tuning"], default="held-out")
    ap.add_argument("--quick", action="store_true", help="six plants")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    seeds = [s for s in range(N_PLANTS) if family.split(s) == args.split]
    if args.quick:
        seeds = seeds[:6]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(identify_plant, seeds))
    text = table(results)
    text += f"\n\n{len(seeds)} plants in {time.perf_counter() - start:.0f} s"
    print(text)
    out = Path("out/accuracy")
    out.mkdir(parents=True, exist_ok=True)
    (out / f"commissioning-{args.split}.md").write_text(text + "\n")
    per = "\n".join(
        f"{s} {k}: "
        + (
            r
            if isinstance(r, str)
            else " ".join(f"{n} {v[0]:+.2f}±{v[1]:.2f}" for n, v in r.items())
        )
        + f" | temperature RMS K {t}"
        for s, k, r, t in results
    )
    (out / f"commissioning-{args.split}-plants.txt").write_text(per + "\n")


if __name__ == "__main__":
    main()
