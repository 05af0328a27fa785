"""Thermal refinement in the service: shown in the estimate, kept over a restart, applied
to the filter and the limits only when the drive says so."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from dcmonitor.estimation.thermal_refinement import RefinementSettings, ThermalRefiner
from dcmonitor.service.forecast import forecast_motor
from dcmonitor.service.schemas import Estimate
from dcmonitor.simulation.plant import Converter, PlantParameters
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import Simulation, simulate
from serving import api_client, authorized
from thermal_rows import COMMISSIONED, DUTY
from thermal_rows import rows as _rows

DURATION_S = 400.0


@pytest.fixture(scope="module")
def run() -> Simulation:
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    return simulate(PlantParameters(converter=Converter(choke_h=0.15)), segs, DURATION_S)


def _stream(client: TestClient, sim: Simulation, t0: float, first_seq: int = 0) -> None:
    for k, lo in enumerate(range(0, sim.t.size, 10_000)):
        part = slice(lo, lo + 10_000)
        r = client.post("/api/v1/drives/m1/samples", json={
            "seq": first_seq + k, "t0": t0 + float(sim.t[lo]), "dt": 0.001,
            "va": sim.va[part].tolist(), "ia": sim.ia[part].tolist()})  # fmt: skip
        assert r.status_code == 200, r.text


def _learnt() -> dict[str, object]:
    """A refiner's state after three hours of a motor with k0 +20 %, H -15 %."""
    ref = ThermalRefiner(COMMISSIONED.at_ambient(20.0), RefinementSettings())
    ref.update(_rows(DUTY))
    return ref.snapshot()


def test_the_estimate_shows_the_refinement_and_a_restart_keeps_it(
    tmp_path: Path, run: Simulation
) -> None:
    url = f"sqlite:///{tmp_path / 'r.db'}"
    with api_client(url) as c:
        authorized(c)
        assert c.post("/api/v1/drives", json={"id": "m1", "cold_at_creation": False}
                      ).status_code == 201  # fmt: skip
        _stream(c, run, time.time() - DURATION_S - 30.0)
        ref = c.get("/api/v1/drives/m1/estimate").json()["refinement"]
        assert 4.0 <= ref["evidence_blocks"] <= 6.0  # 400 s: six 60 s blocks, five pairs
        assert ref["applied"] is False
        assert abs(ref["k0_drift_pct"]) < 30.0
    with api_client(url) as c:
        authorized(c)
        again = c.get("/api/v1/drives/m1/estimate").json()["refinement"]
        assert again == ref


def test_refined_values_reach_the_filter_and_the_limits_only_when_switched_on(
    client: TestClient, run: Simulation
) -> None:
    assert client.post("/api/v1/drives", json={"id": "m1", "cold_at_creation": False}
                       ).status_code == 201  # fmt: skip
    t0 = time.time() - 2 * DURATION_S - 60.0
    _stream(client, run, t0)
    fleet = client.app.state.fleet  # type: ignore[attr-defined]
    fleet.runtime("m1").refiner.restore(_learnt())
    _stream(client, run, t0 + DURATION_S + 10.0, first_seq=100)
    est = client.get("/api/v1/drives/m1/estimate").json()
    assert est["refinement"]["k0_drift_pct"] > 5.0 and est["refinement"]["h_drift_pct"] < -5.0
    assert est["refinement"]["applied"] is False
    assert fleet.runtime("m1").estimator.motor.k0 == COMMISSIONED.k0
    # What any process (a sharded service's non-owner too) forecasts with, from the
    # estimate alone, is the motor the owner's limits use.
    rt = fleet.runtime("m1")
    assert forecast_motor(rt.config, Estimate.model_validate(est)) == rt.estimator.thermal_motor
    off_limit = est["limits"]["continuous_current_a"]
    r = client.patch("/api/v1/drives/m1", json={"refine_thermal": True})
    assert r.status_code == 200, r.text
    est = client.get("/api/v1/drives/m1/estimate").json()
    assert est["refinement"]["applied"] is True
    used = fleet.runtime("m1").estimator.motor
    assert used.k0 == pytest.approx(est["refinement"]["k0_w_per_k"])
    assert used.H == pytest.approx(est["refinement"]["h_j_per_k"])
    assert (est["refinement"]["k0_in_use_w_per_k"], est["refinement"]["h_in_use_j_per_k"]) == (
        used.k0, used.H)  # fmt: skip
    rt = fleet.runtime("m1")
    assert forecast_motor(rt.config, Estimate.model_validate(est)) == rt.estimator.thermal_motor
    assert rt.estimator.thermal_motor.k0 != COMMISSIONED.k0
    assert client.get("/api/v1/drives/m1").json()["motor"]["k0"] == COMMISSIONED.k0  # kept
    assert est["limits"]["continuous_current_a"] > off_limit  # more heat transfer: a higher limit
