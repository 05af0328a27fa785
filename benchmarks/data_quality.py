"""The data-quality study: the checks' statistics on healthy runs, and each fault injected.

``python -m benchmarks.data_quality`` simulates every named scenario at 1 kHz and the
family members of seeds 0-5 in all six duties (about 56 h of drive time, ~15 min), runs
the default estimator with the nominal motor over each, and prints the largest window
statistics and any sample held or flagged. Then it injects each fault of
:mod:`dcmonitor.simulation.sensor_faults` for 55 s at running moments of some of those
runs and prints, per fault: the detection time, the largest departure of the held
temperature from the last good estimate plus the single-node prediction, that of the
held speed, and when the hold ended after the fault. ``--quick`` takes three scenarios,
two family members and fewer moments.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterator

import numpy as np

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics import thermal
from dcmonitor.simulation import family
from dcmonitor.simulation.runner import run_scenario
from dcmonitor.simulation.scenarios import SCENARIOS
from dcmonitor.simulation.sensor_faults import SensorFault, inject
from dcmonitor.simulation.simulator import Simulation, simulate

FAULT_S = 55.0
FAULTS: list[tuple[str, str, dict[str, float]]] = [
    ("frozen", "frozen", {}),
    ("frozen at 0 A", "frozen", {"value_a": 0.0}),
    ("flat top at 70 %", "flat_top", {"level_fraction": 0.7}),
    ("sign reversed", "sign_swap", {}),
    ("current lost", "dropout", {}),
    ("lost, 220 V", "dropout", {"voltage_v": 220.0}),
]
#: (run, fault starts s): running moments (and a standstill for the 220 V case).
MOMENTS = [("paper-heating", [1200.0, 4000.0]), ("erratic", [900.0, 2500.0, 4000.0]),
           ("low-speed-high-current", [1500.0]), ("cooling-at-rest", [1200.0]),
           ("family 3 heating", [1500.0]), ("family 5 erratic", [2500.0]),
           ("family 2 low-speed-high-current", [1200.0])]  # fmt: skip


def _member_run(seed: int, duty: str) -> Simulation:
    m = family.member(seed, duty)
    return simulate(m.plant_for_run(), m.segments(), m.duty.duration_s, 1000.0, seed=m.seed,
                    initial_rise_k=m.duty.initial_rise_k)  # fmt: skip


def healthy_runs(quick: bool) -> Iterator[tuple[str, Simulation]]:
    names = ["paper-heating", "erratic", "low-speed-high-current"] if quick else list(SCENARIOS)
    for name in names:
        yield name, run_scenario(name, 1000.0)
    members = [(3, "erratic"), (5, "low-speed-high-current")] if quick else [
        (s, d) for s in range(6) for d in family.DUTIES]  # fmt: skip
    for seed, duty in members:
        yield f"family {seed} {duty}", _member_run(seed, duty)


def _run(name: str) -> Simulation:
    if name.startswith("family "):
        _, seed, duty = name.split(" ", 2)
        return _member_run(int(seed), duty)
    return run_scenario(name, 1000.0)


def healthy(quick: bool) -> None:
    print(f"{'run':36s} {'h':>5s} {'nis max':>8s} {'stuck max':>9s} {'frozen max s':>12s} "
          f"{'held':>5s} {'flagged':>7s}")  # fmt: skip
    for name, sim in healthy_runs(quick):
        sc = SCENARIOS.get(name)
        motor = sc.configured_motor if sc and sc.configured_motor else family.NOMINAL
        est = DriveEstimator(motor, EstimatorSettings())
        out = est.process(sim.t, sim.va, sim.ia, every_s=1.0)
        c = est.counters
        print(f"{name:36s} {sim.t[-1] / 3600:5.2f} {out.nis_max.max():8.3f} "
              f"{out.stuck_max.max():9.3f} {out.frozen_max_s.max():12.3f} {c.held:5d} "
              f"{c.flagged:7d}", flush=True)  # fmt: skip


def faults(quick: bool) -> None:
    moments = MOMENTS[:3] if quick else MOMENTS
    print(
        f"{'run':32s} {'at s':>6s} {'fault':18s} {'flagged after s':>15s} "
        f"{'|theta - held model| K':>22s} {'|omega - held| rad/s':>20s} {'clear s':>7s}"
    )
    for name, starts in moments:
        sim = _run(name)
        for start in starts:
            k = int(np.searchsorted(sim.t, start))
            base = DriveEstimator(family.NOMINAL)
            base.process(sim.t[:k], sim.va[:k], sim.ia[:k], every_s=1.0)
            snap = base.snapshot()
            theta0, omega0 = float(base.state[2]), float(base.state[1])
            current, speed = base.operating_point
            motor = family.NOMINAL.at_ambient(base.ambient_c)
            b = int(np.searchsorted(sim.t, start + FAULT_S + 30.0))
            for label, kind, opts in FAULTS:
                fault = SensorFault(kind, start, start + FAULT_S, **opts)  # type: ignore[arg-type]
                va, ia = inject(sim.t[k:b], sim.va[k:b], sim.ia[k:b], fault)
                est = DriveEstimator(family.NOMINAL)
                est.restore(snap)
                out = est.process(sim.t[k:b], va, ia, every_s=0.05)
                flagged = out.flagged_fraction > 0.0
                if not flagged.any():
                    print(f"{name:32s} {start:6.0f} {label:18s} {'not flagged':>15s}")
                    continue
                t_flag = float(out.t_s[flagged][0])
                sel = flagged & (out.t_s < start + FAULT_S)
                model = [thermal.rise_after_k(motor, current, speed, theta0, t - sim.t[k - 1])
                         for t in out.t_s[sel]]  # fmt: skip
                d_theta = float(np.max(np.abs(out.theta_k[sel] - model))) if sel.any() else 0.0
                d_omega = float(np.max(np.abs(out.omega_rad_s[sel] - omega0))) if sel.any() else 0.0
                free = out.t_s[(out.t_s >= start + FAULT_S) & (out.held_fraction == 0.0)]
                clear = float(free[0]) - (start + FAULT_S) if free.size else math.nan
                print(f"{name:32s} {start:6.0f} {label:18s} {t_flag - start:15.2f} "
                      f"{d_theta:22.2f} {d_omega:20.2f} {clear:7.2f}", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.data_quality", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="a few runs and moments only")
    args = ap.parse_args()
    print(
        "== healthy runs: the checks' statistics (thresholds: nis 1.0, stuck 0.3, frozen 0.2 s) =="
    )
    healthy(args.quick)
    print(f"\n== each fault for {FAULT_S:.0f} s ==")
    faults(args.quick)


if __name__ == "__main__":
    main()
