"""The cooling-fault detector on thermal histories with a known truth.

Rows come from a single-node motor whose k0 and H are 30 % and 20 % off the
nominal ones (the detector must learn the motor, not trust the nameplate),
with the noise of the filter's temperature (a slow random walk of ~0.3 K),
and a ventilation fault that cuts the heat transfer by 35 % at 70 min.
"""

import math

import numpy as np
import pytest

from dcmonitor.estimation.cooling import CoolingMonitor, CoolingSettings, CoolingStatus
from dcmonitor.physics.parameters import MotorParameters

NOMINAL = MotorParameters()
PLANT = NOMINAL.model_copy(update={"k0": NOMINAL.k0 * 1.3, "H": NOMINAL.H * 0.8})
FAULT_S = 4200.0
Rows = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _rows(current_a: np.ndarray, speed: np.ndarray, fault_s: float | None,
          repaired_s: float | None = None, seed: int = 1) -> Rows:  # fmt: skip
    """1 s rows of a single-node motor (PLANT) with its cooling cut by 35 % from fault_s."""
    n = current_a.size
    t = np.arange(1.0, n + 1.0)
    theta = np.empty(n)
    th = 0.0
    m = PLANT
    for k in range(n):
        g = m.k0 * (1.0 + m.kT * speed[k])
        if fault_s is not None and t[k] >= fault_s and (repaired_s is None or t[k] < repaired_s):
            g *= 0.65
        p = current_a[k] ** 2 * m.Ra0 * (1.0 + m.alpha * th) + m.k_ir * speed[k] ** 2
        th += (p - g * th) / m.H
        theta[k] = th
    rng = np.random.default_rng(seed)
    noise = np.cumsum(rng.normal(0.0, 0.02, n))
    noise -= np.convolve(noise, np.ones(600) / 600, mode="same")  # bounded, ~0.3 K, slow
    return (t, theta + noise, current_a, speed, np.ones(n))


def _feed(
    mon: CoolingMonitor, rows: Rows, lo: int = 0, hi: int | None = None
) -> list[CoolingStatus]:
    return mon.update_arrays(*(c[lo:hi] for c in rows))


def _first_alarm(rows: Rows, chunk: int = 1000) -> float | None:
    mon = CoolingMonitor(NOMINAL)
    for lo in range(0, rows[0].size, chunk):
        for st in _feed(mon, rows, lo, lo + chunk):
            if st.alarm:
                return st.since_s
    return None


def test_a_ventilation_fault_alarms_within_15_minutes() -> None:
    n = 110 * 60
    rows = _rows(np.full(n, 7.75), np.full(n, 86.0), FAULT_S)
    since = _first_alarm(rows)
    assert since is not None and 0.0 < since - FAULT_S <= 15 * 60


def test_a_healthy_motor_30_percent_off_its_nameplate_never_alarms() -> None:
    n = 180 * 60
    assert _first_alarm(_rows(np.full(n, 7.75), np.full(n, 86.0), None)) is None


def test_load_steps_and_stops_are_not_a_fault() -> None:
    rng = np.random.default_rng(4)
    current = np.repeat(rng.uniform(0.0, 9.0, 18), 600)  # a new load every 10 min
    speed = np.where(current > 1.0, 86.0, 0.0)
    current = np.where(current > 1.0, current, 0.0)
    assert _first_alarm(_rows(current, speed, None)) is None


def test_the_alarm_holds_while_the_fault_lasts_and_clears_when_repaired() -> None:
    n = 240 * 60
    rows = _rows(np.full(n, 7.75), np.full(n, 86.0), FAULT_S, repaired_s=150 * 60.0)
    mon = CoolingMonitor(NOMINAL)
    statuses = _feed(mon, rows)
    at = {round(st_t): st for st_t, st in zip(np.arange(1, len(statuses) + 1) * 60.0, statuses,
                                               strict=True)}  # fmt: skip
    assert at[140 * 60].alarm and at[140 * 60].residual_k > 10.0  # 70 min into the fault
    assert not statuses[-1].alarm  # repaired at 150 min: the motor cooled back to its model
    assert math.isnan(statuses[0].residual_k)


def test_snapshot_resumes_exactly() -> None:
    n = 100 * 60
    rows = _rows(np.full(n, 7.75), np.full(n, 86.0), FAULT_S)
    expected = _feed(CoolingMonitor(NOMINAL), rows)[-1]
    first = CoolingMonitor(NOMINAL)
    _feed(first, rows, 0, n // 2 + 17)  # mid-block
    resumed = CoolingMonitor(NOMINAL)
    resumed.restore(first.snapshot())
    assert _feed(resumed, rows, n // 2 + 17)[-1] == expected
    assert expected.alarm


def test_a_malformed_snapshot_is_refused_and_changes_nothing() -> None:
    mon = CoolingMonitor(NOMINAL)
    before = mon.snapshot()
    with pytest.raises(ValueError, match="^cooling: malformed snapshot"):
        mon.restore({"blocks": "x"})
    assert mon.snapshot() == before


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="fit_blocks"):
        CoolingSettings(fit_blocks=1)


def test_rows_at_another_resolution_and_a_downtime() -> None:
    n = 110 * 60
    rows = _rows(np.full(n, 7.75), np.full(n, 86.0), FAULT_S)
    every5 = tuple(c[4::5] for c in rows)  # 5 s rows: blocks are by time, not by rows
    since = _first_alarm(every5)  # type: ignore[arg-type]
    assert since is not None and 0.0 < since - FAULT_S <= 15 * 60
    mon = CoolingMonitor(NOMINAL)
    _feed(mon, rows)
    assert mon.status.alarm
    later = (rows[0][-600:] + 7200.0, *rows[1:])  # two hours down, then the same heat
    statuses = mon.update_arrays(later[0], *(c[-600:] for c in later[1:]))
    assert statuses and all(st.alarm for st in statuses)  # the verdict stands
