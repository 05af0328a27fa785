"""A ventilation failure raises the `cooling` alarm through the service; a healthy run does not.

A plant of the family (two-node thermal truth, parameters off the nominal
motor) runs the paper's full load; at 70 min its heat transfer drops 20 %
and the fan effect is lost. The drive is configured with the nominal motor
and the plant's cold resistance (as after a cold calibration). Stamped
relative to now, so that retention and "not from the future" keep holding.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from dcmonitor.simulation import family
from dcmonitor.simulation.simulator import Simulation, simulate

SEED = 35
DURATION_S = 92 * 60.0
BATCH = 10_000  # 10 s at 1 kHz


def _sim(fault: bool) -> Simulation:
    m = family.member(SEED, "ventilation-failure")
    plant = m.plant_for_run() if fault else m.plant
    return simulate(plant, m.segments(), DURATION_S, 1000.0, seed=SEED)


@pytest.fixture(scope="module")
def faulty() -> Simulation:
    return _sim(fault=True)


def _stream(client: TestClient, sim: Simulation) -> float:
    """Create the drive and send the run; returns the epoch time of its first sample."""
    ra0 = family.plant(SEED).motor.Ra0
    motor = family.NOMINAL.model_copy(update={"Ra0": ra0}).model_dump()
    r = client.post("/api/v1/drives", json={"id": "fan", "motor": motor})
    assert r.status_code == 201, r.text
    t0 = time.time() - DURATION_S - 60.0
    for seq, lo in enumerate(range(0, sim.t.size, BATCH)):
        part = slice(lo, lo + BATCH)
        batch = {"seq": seq, "t0": t0 + float(sim.t[lo]), "dt": 0.001,
                 "va": sim.va[part].tolist(), "ia": sim.ia[part].tolist()}  # fmt: skip
        r = client.post("/api/v1/drives/fan/samples", json=batch)
        assert r.status_code == 200, r.text
    return t0


def test_a_ventilation_failure_raises_the_cooling_alarm(
    client: TestClient, faulty: Simulation
) -> None:
    t0 = _stream(client, faulty)
    est = client.get("/api/v1/drives/fan/estimate").json()
    cooling = est["cooling"]
    assert cooling["alarm"] is True
    assert cooling["residual_k"] > cooling["threshold_k"] >= 2.5
    fault_at = t0 + family.FAULT_AT_S
    assert fault_at < cooling["since"] <= fault_at + 20 * 60  # 14 min on the tuning family
    assert est["alarm"] == "warning"
    active = client.get("/api/v1/alarms", params={"active": True}).json()
    (alarm,) = [a for a in active if a["kind"] == "cooling"]
    assert alarm["level"] == "warning" and alarm["drive_id"] == "fan"
    ack = client.post(f"/api/v1/alarms/{alarm['id']}/ack", json={"by": "maintenance"}).json()
    assert ack["acked_by"] == "maintenance"


def test_the_healthy_run_of_the_same_plant_raises_none(client: TestClient) -> None:
    _stream(client, _sim(fault=False))
    est = client.get("/api/v1/drives/fan/estimate").json()
    assert est["cooling"]["alarm"] is False
    assert np.isfinite(est["cooling"]["residual_k"])  # judged, and found healthy
    alarms = client.get("/api/v1/alarms").json()
    assert not [a for a in alarms if a["kind"] == "cooling"]
