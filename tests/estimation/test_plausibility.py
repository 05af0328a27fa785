"""Implausible samples are caught and held, not believed: the kernel's data-quality checks
on the thyristor drive simulator (a few minutes at 1 kHz, the nominal motor configured).

Two healthy runs: without a choke (discontinuous conduction, speed and load steps, a stop
and a restart) and with the paper's 150 mH choke at full load. Each fault of the current
channel is injected into them while the drive runs (and the lost current at standstill),
and compared with the same estimator on the healthy samples.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from dcmonitor.estimation import layout
from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.estimation.results import Estimates
from dcmonitor.estimation.settings import PAPER_TUNING, EstimatorSettings
from dcmonitor.physics import thermal
from dcmonitor.simulation.family import NOMINAL
from dcmonitor.simulation.plant import PlantParameters
from dcmonitor.simulation.scenarios import CHOKE, PAPER_LOAD_NM_S
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.sensor_faults import SensorFault, inject
from dcmonitor.simulation.simulator import Simulation, simulate

FAULT_S = 20.0  # how long each fault lasts, s
ROW_S = 0.25  # row interval of the checks, s


@dataclass(frozen=True)
class Run:
    t: np.ndarray
    va: np.ndarray
    ia: np.ndarray


def _run(sim: Simulation) -> Run:
    return Run(sim.t, sim.va, sim.ia)


@pytest.fixture(scope="module")
def dcm() -> Run:
    """No choke: speed steps 60 -> 90 rad/s, a stop at 80 s, restarts at 110 and 150 s."""
    segments = [Segment(0.0, 60.0, 0.03, 2.0), Segment(45.0, 90.0, 0.02, 4.0),
                Segment(80.0, enabled=False, load_nm=1.0), Segment(110.0, 30.0, 0.0, 6.0),
                Segment(150.0, 75.0, 0.05, 1.0)]  # fmt: skip
    return _run(simulate(PlantParameters(), segments, 240.0, 1000.0, seed=3))


@pytest.fixture(scope="module")
def choke() -> Run:
    """The paper's full load (86 rad/s, 7.75 A) with its 150 mH choke, from cold."""
    segments = [Segment(0.0, 86.0, PAPER_LOAD_NM_S)]
    return _run(simulate(PlantParameters(converter=CHOKE), segments, 150.0, 1000.0, seed=4))


def _process(
    run: Run,
    va: np.ndarray | None = None,
    ia: np.ndarray | None = None,
    settings: EstimatorSettings | None = None,
) -> tuple[DriveEstimator, Estimates]:
    est = DriveEstimator(NOMINAL, settings or EstimatorSettings())
    out = est.process(run.t, run.va if va is None else va, run.ia if ia is None else ia,
                      every_s=ROW_S)  # fmt: skip
    return est, out


@pytest.fixture(scope="module")
def healthy(dcm: Run, choke: Run) -> dict[str, tuple[DriveEstimator, Estimates]]:
    return {"dcm": _process(dcm), "choke": _process(choke)}


def _states(out: Estimates) -> np.ndarray:
    return np.column_stack([out.t_s, out.ia_hat_a, out.omega_rad_s, out.theta_k,
                            out.load_torque_nm, out.inductance_ratio, out.var_theta_k2,
                            out.var_omega_rad2_s2, out.innovation_rms_a, out.ia_rms_a])  # fmt: skip


@pytest.mark.parametrize("name", ["dcm", "choke"])
def test_healthy_runs_are_never_held(
    healthy: dict[str, tuple[DriveEstimator, Estimates]], name: str
) -> None:
    est, out = healthy[name]
    s = EstimatorSettings()
    assert (est.counters.held, est.counters.flagged, est.counters.episodes) == (0, 0, 0)
    assert np.all(out.flagged_fraction == 0.0) and np.all(out.implausible_checks == 0)
    assert est.data_quality.plausible and est.last_implausible_episode is None
    # Each statistic stays clear of its threshold (the healthy maxima, 0.69 and 0.2 without a
    # choke from the rail-clipped start-up peaks, are those of the whole scenario study).
    assert out.nis_max.max() < 0.8 * s.implausible_nis
    assert out.stuck_max.max() < 0.8 * s.stuck_fraction
    assert out.frozen_max_s.max() < 0.1 * s.frozen_current_s


def test_the_checks_change_nothing_on_healthy_data(
    dcm: Run, healthy: dict[str, tuple[DriveEstimator, Estimates]]
) -> None:
    _, off = _process(dcm, settings=EstimatorSettings(plausibility_checks=False))
    np.testing.assert_array_equal(_states(off), _states(healthy["dcm"][1]))
    np.testing.assert_array_equal(off.nis_max, healthy["dcm"][1].nis_max)  # still reported


# (run, fault start s, kind, options, a check that must fire)
FAULTS = [
    ("dcm", 60.0, "frozen", {}, "frozen"),
    ("dcm", 60.0, "frozen", {"value_a": 0.0}, "current_lost"),
    ("dcm", 200.0, "flat_top", {"level_fraction": 0.7}, "flat_topped"),
    ("dcm", 60.0, "sign_swap", {}, "sign_reversed"),
    ("dcm", 200.0, "dropout", {}, "current_lost"),
    ("dcm", 95.0, "dropout", {"voltage_v": 220.0}, "current_lost"),  # at standstill
    ("choke", 100.0, "frozen", {}, "frozen"),
    ("choke", 100.0, "flat_top", {"level_fraction": 0.7}, "flat_topped"),
    ("choke", 100.0, "sign_swap", {}, "sign_reversed"),
    ("choke", 100.0, "dropout", {"voltage_v": 220.0}, "current_lost"),
]


@dataclass(frozen=True)
class Faulted:
    est: DriveEstimator
    out: Estimates  # from just before the fault on
    start_s: float
    good: np.ndarray  # the state just before the fault
    operating_point: tuple[float, float]  # RMS A, mean rad/s over the second before it


def _faulted(run: Run, start_s: float, kind: str, options: dict[str, Any],
             settings: EstimatorSettings | None = None) -> Faulted:  # fmt: skip
    fault = SensorFault(kind, start_s, start_s + FAULT_S, **options)  # type: ignore[arg-type]
    va, ia = inject(run.t, run.va, run.ia, fault)
    est = DriveEstimator(NOMINAL, settings or EstimatorSettings())
    k = int(np.searchsorted(run.t, start_s))
    est.process(run.t[:k], va[:k], ia[:k], every_s=ROW_S)
    good, point = est.state, est.operating_point
    return Faulted(est, est.process(run.t[k:], va[k:], ia[k:], every_s=ROW_S), start_s, good,
                   point)  # fmt: skip


@pytest.fixture(scope="module")
def faulted(dcm: Run, choke: Run) -> dict[int, Faulted]:
    runs = {"dcm": dcm, "choke": choke}
    return {i: _faulted(runs[r], t0, kind, opt) for i, (r, t0, kind, opt, _) in enumerate(FAULTS)}


@pytest.mark.parametrize(
    "case",
    range(len(FAULTS)),
    ids=[f"{r}-{k}-{t0:.0f}s-{list(o.values())}" for r, t0, k, o, _ in FAULTS],
)
def test_each_fault_is_flagged_within_5_s_and_held_as_a_prediction(
    faulted: dict[int, Faulted], healthy: dict[str, tuple[DriveEstimator, Estimates]], case: int
) -> None:
    name, start, _, _, check = FAULTS[case]
    f = faulted[case]
    out, t = f.out, f.out.t_s
    flagged = out.flagged_fraction > 0.0
    first = t[flagged][0]
    assert 0.0 < first - start <= 5.0  # s
    during = (t >= first + ROW_S) & (t < start + FAULT_S)
    assert np.all(out.flagged_fraction[during] == 1.0)
    assert check in set().union(*(_names(c) for c in out.implausible_checks[during]))
    # Held: the last good temperature carried by the single-node model at the last good
    # operating point, within 5 K (it is within a few tenths); the speed held, not run away.
    current, speed = f.operating_point
    motor = NOMINAL.at_ambient(20.0)
    t_good = start - 1e-3
    predicted = [thermal.rise_after_k(motor, current, speed, float(f.good[2]), tt - t_good)
                 for tt in t[during]]  # fmt: skip
    assert np.max(np.abs(out.theta_k[during] - predicted)) < 1.0  # K
    assert np.max(np.abs(out.omega_rad_s[during] - f.good[1])) < 10.0  # rad/s
    assert np.all(out.observable_fraction[during] == 0.0)  # a prediction, not observed
    # Plausible again: the hold ends within seconds, and the estimate rejoins the healthy one.
    after = t >= start + FAULT_S
    assert t[after & (out.held_fraction == 0.0)][0] - (start + FAULT_S) < 3.0
    _, ref = healthy[name]
    k_ref = np.searchsorted(ref.t_s, t[-1])
    assert ref.t_s[k_ref] == t[-1]
    assert abs(out.theta_k[-1] - ref.theta_k[k_ref]) < 1.5  # K
    assert abs(out.omega_rad_s[-1] - ref.omega_rad_s[k_ref]) < 2.0  # rad/s
    assert f.est.counters.episodes == 1 and f.est.data_quality.plausible


def _names(bits: int) -> set[str]:
    from dcmonitor.estimation.results import check_names

    return set(check_names(int(bits)))


def test_the_estimator_says_since_when_and_why(dcm: Run) -> None:
    va, ia = inject(dcm.t, dcm.va, dcm.ia, SensorFault("frozen", 60.0, 80.0))
    est = DriveEstimator(NOMINAL)
    k = int(np.searchsorted(dcm.t, 70.0))
    est.process(dcm.t[:k], va[:k], ia[:k])
    dq = est.data_quality
    assert not dq.plausible and est.held
    assert dq.since_s is not None and 59.0 < dq.since_s < 60.0  # the last good state held
    assert dq.flagged_at_s is not None and 60.0 < dq.flagged_at_s < 62.0
    assert dq.reason == "current frozen" and "frozen" in dq.check_names
    assert est.last_implausible_episode is None
    est.process(dcm.t[k:], va[k:], ia[k:])
    assert est.data_quality.plausible and not est.held
    ep = est.last_implausible_episode
    assert ep is not None and ep.since_s == dq.since_s and ep.flagged_at_s == dq.flagged_at_s
    assert 80.0 < ep.ended_at_s < 83.0 and ep.reason == "current frozen"
    assert est.counters.episodes == 1
    assert est.counters.flagged == pytest.approx(1000 * (ep.ended_at_s - ep.flagged_at_s), abs=2)


def test_a_fault_is_judged_the_same_in_any_batches(choke: Run) -> None:
    va, ia = inject(choke.t, choke.va, choke.ia, SensorFault("sign_swap", 100.0, 120.0))
    whole = DriveEstimator(NOMINAL).process(choke.t, va, ia, every_s=0.5)
    est = DriveEstimator(NOMINAL)
    parts = [est.process(choke.t[i : i + 1371], va[i : i + 1371], ia[i : i + 1371], every_s=0.5)
             for i in range(0, choke.t.size, 1371)]  # fmt: skip
    joined = [np.concatenate([getattr(p, f) for p in parts if len(p)])
              for f in ("theta_k", "omega_rad_s", "flagged_fraction", "nis_max")]  # fmt: skip
    for got, field in zip(joined, ("theta_k", "omega_rad_s", "flagged_fraction", "nis_max"),
                          strict=True):  # fmt: skip
        np.testing.assert_array_equal(got, getattr(whole, field))
    assert whole.flagged_fraction.max() == 1.0


def test_a_snapshot_taken_while_held_resumes_exactly(choke: Run) -> None:
    va, ia = inject(choke.t, choke.va, choke.ia, SensorFault("dropout", 100.0, 120.0))
    whole = DriveEstimator(NOMINAL).process(choke.t, va, ia, every_s=0.5)
    first = DriveEstimator(NOMINAL)
    k = int(np.searchsorted(choke.t, 110.0))
    first.process(choke.t[:k], va[:k], ia[:k], every_s=0.5)
    assert not first.data_quality.plausible
    resumed = DriveEstimator(NOMINAL)
    resumed.restore(json.loads(json.dumps(first.snapshot())))
    assert not resumed.data_quality.plausible and resumed.held
    rest = resumed.process(choke.t[k:], va[k:], ia[k:], every_s=0.5)
    n = len(rest)
    np.testing.assert_array_equal(rest.theta_k, whole.theta_k[-n:])
    np.testing.assert_array_equal(rest.flagged_fraction, whole.flagged_fraction[-n:])


def test_a_snapshot_from_before_the_checks_is_restored(choke: Run) -> None:
    est = DriveEstimator(NOMINAL)
    est.process(choke.t[:20_000], choke.va[:20_000], choke.ia[:20_000])
    snap = est.snapshot()
    snap["carry"] = snap["carry"][: layout.N_CARRY_V1]  # as the version before stored it
    old = DriveEstimator(NOMINAL)
    old.restore(snap)
    np.testing.assert_array_equal(old.state, est.state)
    assert old.data_quality.plausible and old.operating_point == est.operating_point
    old.process(choke.t[20_000:40_000], choke.va[20_000:40_000], choke.ia[20_000:40_000])
    assert old.counters.held == 0


def test_the_paper_three_state_filter_is_checked_too(choke: Run) -> None:
    settings = EstimatorSettings(**PAPER_TUNING)
    f = _faulted(choke, 100.0, "frozen", {"value_a": 0.0}, settings)
    first = f.out.t_s[f.out.flagged_fraction > 0.0][0]
    assert 0.0 < first - 100.0 <= 5.0
    assert abs(f.out.omega_rad_s[f.out.t_s < 120.0].max() - f.good[1]) < 10.0


def test_with_the_checks_off_nothing_is_held_but_the_statistics_show(choke: Run) -> None:
    off = EstimatorSettings(plausibility_checks=False)
    f = _faulted(choke, 100.0, "dropout", {"voltage_v": 220.0}, off)
    assert f.est.counters.held == 0 and np.all(f.out.flagged_fraction == 0.0)
    assert f.out.nis_max.max() > 10.0 * EstimatorSettings().implausible_nis
    # ... and the estimate believes the samples: the motor "coasts" at 220 V / ke.
    assert f.out.omega_rad_s.max() > 200.0 and math.isfinite(f.out.theta_k.max())


def test_the_fingerprint_of_default_checks_is_that_of_before_them() -> None:
    """Snapshots of the version before the checks restore without other_parameters: the
    fingerprint of default checks is the one that version gave (the paper's motor with the
    default settings, and with PAPER_TUNING). The default ra0_relative_sd was 0.02 then (a
    drive's record keeps the value it was configured with)."""
    before = EstimatorSettings(ra0_relative_sd=0.02)
    assert DriveEstimator(NOMINAL, before).fingerprint() == "1cabc7f4f625f6db"
    paper = EstimatorSettings(**PAPER_TUNING, ra0_relative_sd=0.02)
    assert DriveEstimator(NOMINAL, paper).fingerprint() == "98c92da462cf7fe5"
    other = DriveEstimator(NOMINAL, EstimatorSettings(implausible_nis=2.0)).fingerprint()
    assert other != DriveEstimator(NOMINAL).fingerprint()
