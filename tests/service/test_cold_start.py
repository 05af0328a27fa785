"""The service's cold-start calibrator on the thyristor drive simulator, batch by batch."""

import numpy as np
import pytest

from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.cold_start import ColdCalibrator, Outcome
from dcmonitor.simulation.plant import Converter, PlantParameters
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import Simulation, simulate

CONFIGURED = MotorParameters()
SETTINGS = EstimatorSettings()
FULL_LOAD = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]


def _run(rise_k: float) -> Simulation:
    plant = PlantParameters(motor=MotorParameters(Ra0=3.43 * 1.06),
                            converter=Converter(choke_h=0.15))  # fmt: skip
    return simulate(plant, FULL_LOAD, 330.0, initial_rise_k=rise_k)


def _feed(cal: ColdCalibrator, sim: Simulation, t_offset: float = 0.0) -> list[Outcome]:
    out = []
    for lo in range(0, sim.t.size, 1000):
        s = slice(lo, lo + 1000)
        cal.note_standstill(sim.t[s] + t_offset, sim.ia[s], CONFIGURED, 0.1)
        o = cal.feed(sim.t[s] + t_offset, sim.va[s], sim.ia[s], CONFIGURED, SETTINGS, 20.0)
        if o is not None:
            out.append(o)
    return out


@pytest.fixture(scope="module")
def cold() -> Simulation:
    return _run(0.0)


def test_a_new_drive_calibrates_once_from_its_first_run(cold: Simulation) -> None:
    cal = ColdCalibrator()
    cal.arm("new drive")
    outcomes = _feed(cal, cold)
    assert len(outcomes) == 1
    o = outcomes[0]
    assert o.applied and o.reason == "new drive"
    assert o.ratio == pytest.approx(1.06, abs=0.006)
    assert o.ra0_ohm == pytest.approx(3.43 * o.ratio)
    assert cal.armed_reason is None  # disarmed: the motor is warm now


def test_unarmed_it_does_nothing(cold: Simulation) -> None:
    assert _feed(ColdCalibrator(), cold) == []


def test_a_warm_motor_is_refused_with_its_factor_and_nothing_applied() -> None:
    cal = ColdCalibrator()
    cal.arm("declared cold")
    (o,) = _feed(cal, _run(40.0))
    assert not o.applied and o.ra0_ohm is None
    assert o.ratio is not None and o.ratio > 1.15
    assert o.message.startswith("Ra0: the cold start reads 1.")


def _stand(cal: ColdCalibrator, t0: float, duration_s: float) -> float:
    """Samples of a motor at rest (no current, a little noise) at 1 Hz; returns their end."""
    t = t0 + np.arange(1.0, duration_s + 1.0)
    ia = np.random.default_rng(3).normal(0.0, 0.01, t.size)
    for lo in range(0, t.size, 3600):
        cal.note_standstill(t[lo : lo + 3600], ia[lo : lo + 3600], CONFIGURED, 0.1)
        assert cal.feed(t[lo:lo + 3600], np.zeros(t[lo:lo + 3600].size), ia[lo:lo + 3600],
                        CONFIGURED, SETTINGS, 20.0) is None  # fmt: skip
    return float(t[-1])


def test_a_standstill_of_five_time_constants_arms_it(cold: Simulation) -> None:
    tau = CONFIGURED.H / CONFIGURED.k0
    for factor, armed in ((4.9, False), (5.0, True)):
        cal = ColdCalibrator()
        _feed(cal, cold)  # a run: current flowed until 330 s
        end = _stand(cal, 330.0, factor * tau)
        outcomes = _feed(cal, cold, t_offset=end)
        assert bool(outcomes) is armed
        if armed:
            assert outcomes[0].applied and outcomes[0].reason == "standstill of 5.8 h"


def test_noisy_single_samples_are_not_current() -> None:
    cal = ColdCalibrator()
    t = np.arange(1, 60_001) * 1e-3
    ia = np.random.default_rng(4).normal(0.0, 0.05, t.size)  # 4 % of samples above 0.1 A
    for lo in range(0, t.size, 1000):
        cal.note_standstill(t[lo : lo + 1000], ia[lo : lo + 1000], CONFIGURED, 0.1)
    assert cal.snapshot()["standstill_s"] == pytest.approx(60.0, abs=0.01)


def test_a_gap_in_the_data_is_not_a_standstill(cold: Simulation) -> None:
    cal = ColdCalibrator()
    _feed(cal, cold)
    tau = CONFIGURED.H / CONFIGURED.k0
    end = _stand(cal, 330.0 + 3.0 * tau, 3.0 * tau)  # 3 tau without data, then 3 tau at rest
    assert _feed(cal, cold, t_offset=end) == []


def test_snapshot_keeps_an_armed_calibrator_but_drops_a_window_in_progress(
    cold: Simulation,
) -> None:
    cal = ColdCalibrator()
    cal.arm("new drive")
    assert cal.snapshot()["armed"] == "new drive"
    cal.note_standstill(cold.t[:1000], cold.ia[:1000], CONFIGURED, 0.1)
    cal.feed(cold.t[:1000], cold.va[:1000], cold.ia[:1000], CONFIGURED, SETTINGS, 20.0)
    resumed = ColdCalibrator()
    resumed.restore(cal.snapshot())
    assert resumed.armed_reason is None  # the motor warmed while the service was down
