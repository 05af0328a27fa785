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


def _feed(cal: ColdCalibrator, sim: Simulation, t_offset: float = 0.0,
          armed: list[str] | None = None) -> list[Outcome]:  # fmt: skip
    """Feed ``sim`` in 1 s batches; the outcomes, and in ``armed`` the reasons the
    standstill count armed the calibrator for."""
    out = []
    for lo in range(0, sim.t.size, 1000):
        s = slice(lo, lo + 1000)
        reason = cal.note_standstill(sim.t[s] + t_offset, sim.ia[s], CONFIGURED, 0.1)
        if reason is not None and armed is not None:
            armed.append(reason)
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
        reasons: list[str] = []
        outcomes = _feed(cal, cold, t_offset=end, armed=reasons)
        assert bool(outcomes) is armed
        # The batch that arms it says so once (the service records it as an event).
        assert reasons == (["standstill of 5.8 h"] if armed else [])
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


def _half_fed(cold: Simulation, batches: int = 150) -> ColdCalibrator:
    cal = ColdCalibrator()
    cal.arm("new drive")
    for lo in range(0, batches * 1000, 1000):
        s = slice(lo, lo + 1000)
        cal.note_standstill(cold.t[s], cold.ia[s], CONFIGURED, 0.1)
        assert cal.feed(cold.t[s], cold.va[s], cold.ia[s], CONFIGURED, SETTINGS, 20.0) is None
    assert cal.running
    return cal


def _rest(cal: ColdCalibrator, cold: Simulation, start: int = 150) -> list[Outcome]:
    out = []
    for lo in range(start * 1000, cold.t.size, 1000):
        s = slice(lo, lo + 1000)
        cal.note_standstill(cold.t[s], cold.ia[s], CONFIGURED, 0.1)
        o = cal.feed(cold.t[s], cold.va[s], cold.ia[s], CONFIGURED, SETTINGS, 20.0)
        if o is not None:
            out.append(o)
    return out


def test_a_window_in_progress_survives_the_checkpoint_and_calibrates_the_same(
    cold: Simulation,
) -> None:
    """A restart or a scale-out takeover half way through the window: the window goes
    on from the checkpoint (through the store's codec), to the same calibration as
    without the interruption, bit for bit; a copy (a failed batch's undo) is independent."""
    from dcmonitor.service.store import codec

    (straight,) = _rest(_half_fed(cold), cold)
    cal = _half_fed(cold)
    undo = cal.copy()
    resumed = ColdCalibrator()
    resumed.restore(codec.decode(codec.encode(cal.snapshot())), CONFIGURED, SETTINGS)
    assert resumed.running and resumed.armed_reason == "new drive"
    (after,) = _rest(resumed, cold)
    assert after == straight and after.applied
    (from_copy,) = _rest(cal, cold)  # the original, fed on, is untouched by the copy's
    (from_undo,) = _rest(undo, cold)
    assert from_copy == from_undo == straight


def test_a_window_restored_for_another_motor_or_of_an_old_checkpoint(cold: Simulation) -> None:
    """Restored for another motor than the window's (or without one), the arm is dropped:
    the window's filter is not this motor's. A checkpoint written before windows were
    kept holds an arm only while no window had begun, and keeps it."""
    snap = _half_fed(cold).snapshot()
    other = ColdCalibrator()
    other.restore(snap, CONFIGURED.model_copy(update={"Ra0": 3.6}), SETTINGS)
    assert other.armed_reason is None and not other.running
    bare = ColdCalibrator()
    bare.restore(snap)
    assert bare.armed_reason is None
    old = ColdCalibrator()
    old.restore({"armed": "declared cold", "standstill_s": 5.0, "end_t": 10.0})
    assert old.armed_reason == "declared cold" and not old.running


def test_a_gap_or_a_reconfiguration_during_the_window_ends_it_refused(cold: Simulation) -> None:
    cal = _half_fed(cold)
    s = slice(150_000, 151_000)
    o = cal.feed(cold.t[s] + 30.0, cold.va[s], cold.ia[s], CONFIGURED, SETTINGS, 20.0)
    assert o is not None and not o.applied and "gap of 30.0 s" in o.message
    assert cal.armed_reason is None and not cal.running
    cal = _half_fed(cold)
    moved = CONFIGURED.model_copy(update={"Ra0": 3.6})
    o = cal.feed(cold.t[s], cold.va[s], cold.ia[s], moved, SETTINGS, 20.0)
    assert o is not None and not o.applied and "reconfigured" in o.message


def test_the_calibration_does_not_depend_on_the_batch_length(cold: Simulation) -> None:
    """100 ms batches (a row every tenth) calibrate as 1 s batches do, and the window's
    state stays one array of 1 s rows, not a block per batch."""
    (long_batches,) = _feed(ColdCalibrator(armed_reason="new drive"), cold)
    cal = ColdCalibrator(armed_reason="new drive")
    outcomes = []
    for lo in range(0, cold.t.size, 100):
        s = slice(lo, lo + 100)
        o = cal.feed(cold.t[s], cold.va[s], cold.ia[s], CONFIGURED, SETTINGS, 20.0)
        if cal._window is not None:  # the window's own state: its rows in one array
            assert cal._window._rows.shape[0] == 5  # (5, n): no block per batch
        if o is not None:
            outcomes.append(o)
    assert outcomes == [long_batches]


def test_a_batch_undone_during_the_window_leaves_the_calibration_as_without_it(
    cold: Simulation,
) -> None:
    """The fleet saves a drive's runtime before each batch and restores it when the
    batch's commit fails; the gateway then sends the batch again. Half way through the
    window one batch is applied, undone and applied again: the drive calibrates as it
    does without that, bit for bit (the window's state is in the undo, taken once)."""
    from dcmonitor.service.batch import Batch
    from dcmonitor.service.runtime import DriveRuntime
    from dcmonitor.service.schemas import DriveConfig

    def run(undo_at: int | None) -> list[dict[str, object]]:
        rt = DriveRuntime.build("m", DriveConfig())
        rt.cold.arm("new drive")  # as the fleet does for a drive created cold
        events = []
        for k, lo in enumerate(range(0, cold.t.size, 1000)):
            s = slice(lo, lo + 1000)
            batch = Batch(k, float(cold.t[lo]), 0.001, cold.va[s], cold.ia[s])
            saved = rt.save()
            assert "cold" not in saved[0]  # the window is copied once, in saved[5]
            if k == undo_at:
                assert rt.cold.running
                rt.apply(batch, 1.0, saved[0])
                rt.restore(saved)
                saved = rt.save()
            events += [e.detail for e in rt.apply(batch, 1.0, saved[0])[2]
                       if e.kind.startswith("calibration")]  # fmt: skip
        return events

    straight = run(None)
    assert [e["reason"] for e in straight] == ["new drive"]
    assert run(150) == straight
