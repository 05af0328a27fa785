"""The service's cold-start calibrator on the thyristor drive simulator, batch by batch."""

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


def test_a_standstill_of_five_time_constants_arms_it(cold: Simulation) -> None:
    cal = ColdCalibrator()
    _feed(cal, cold)  # a run: current flowed until 330 s
    tau = CONFIGURED.H / CONFIGURED.k0
    short = ColdCalibrator()
    short.restore(cal.snapshot())
    _feed(short, cold, t_offset=330.0 + 4.0 * tau)  # 4 time constants: still warm
    assert short.armed_reason is None
    outcomes = _feed(cal, cold, t_offset=330.0 + 5.0 * tau)
    assert len(outcomes) == 1 and outcomes[0].applied
    assert outcomes[0].reason == "standstill of 5.8 h"  # 5 H/k0 = 5 x 69 min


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
