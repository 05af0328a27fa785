"""The service calibrates a drive's cold resistance on evidence of a cold motor, records it,
refuses a reading no cold winding gives, and says where each drive stands.

The plant's Ra0 is 6 % above the configured (nameplate) value: 15 K of
temperature error for ever unless calibrated. Samples are stamped relative
to now.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import Converter, PlantParameters
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import Simulation, simulate
from serving import api_client, authorized, make_token

DURATION_S = 400.0
BATCH = 10_000
#: A drive created with the admin's word that its motor is at ambient.
COLD = {"id": "m1", "cold_at_creation": True}


def _run(rise_k: float) -> Simulation:
    plant = PlantParameters(motor=MotorParameters(Ra0=3.43 * 1.06),
                            converter=Converter(choke_h=0.15))  # fmt: skip
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=PAPER_LOAD_NM_S)]
    return simulate(plant, segs, DURATION_S, initial_rise_k=rise_k)


@pytest.fixture(scope="module")
def cold() -> Simulation:
    return _run(0.0)


def _stream(client: TestClient, sim: Simulation, t0: float, first_seq: int = 0) -> None:
    for k, lo in enumerate(range(0, sim.t.size, BATCH)):
        part = slice(lo, lo + BATCH)
        batch = {"seq": first_seq + k, "t0": t0 + float(sim.t[lo]), "dt": 0.001,
                 "va": sim.va[part].tolist(), "ia": sim.ia[part].tolist()}  # fmt: skip
        r = client.post("/api/v1/drives/m1/samples", json=batch)
        assert r.status_code == 200, r.text


def _events(client: TestClient, kind: str) -> list[dict[str, object]]:
    now = time.time()
    r = client.get("/api/v1/drives/m1/events", params={"start": now - 86400, "end": now + 60})
    assert r.status_code == 200, r.text
    return [e for e in r.json() if e["kind"] == kind]


def _calibration(client: TestClient) -> dict[str, object]:
    r = client.get("/api/v1/drives/m1/calibration")
    assert r.status_code == 200, r.text
    return r.json()  # type: ignore[no-any-return]


def test_a_drive_created_cold_calibrates_ra0_on_its_first_run(
    client: TestClient, cold: Simulation
) -> None:
    assert client.post("/api/v1/drives", json=COLD).status_code == 201
    assert _calibration(client)["state"] == "armed"
    _stream(client, cold, time.time() - DURATION_S - 30.0)
    (event,) = _events(client, "calibration")
    assert event["reason"] == "new drive"
    assert event["factor"] == pytest.approx(1.06, abs=0.006)
    assert event["ra0_before_ohm"] == 3.43
    drive = client.get("/api/v1/drives/m1").json()
    assert drive["motor"]["Ra0"] == pytest.approx(event["ra0_ohm"])
    # Read to better than 1 % on a thyristor drive, and weighed with the datasheet's 5 %.
    assert drive["estimator"]["ra0_relative_sd"] == event["ra0_relative_sd"]
    assert 0.005 <= float(event["ra0_relative_sd"]) < 0.01  # type: ignore[arg-type]
    est = client.get("/api/v1/drives/m1/estimate").json()
    truth = float(cold.truth_column("theta_w")[-1])
    assert abs(est["temperature_rise_k"] - truth) < 1.5  # uncalibrated: 15 K off
    assert not _events(client, "calibration_refused")
    st = _calibration(client)
    assert st["state"] == "calibrated" and st["factor"] == event["factor"]
    assert st["ra0_relative_sd"] == event["ra0_relative_sd"] and st["t"] == event["t"]
    assert str(st["reason"]).startswith("calibrated (new drive): Ra0 x 1.0")


def test_a_first_run_no_cold_winding_gives_is_refused_recorded_and_not_applied(
    client: TestClient,
) -> None:
    """Created cold on an admin's word, but 50 K warm: it reads 20 % more resistance, 3.6 sd
    of the datasheet's 5 %, which no cold winding of this motor gives."""
    assert client.post("/api/v1/drives", json=COLD).status_code == 201
    _stream(client, _run(50.0), time.time() - DURATION_S - 30.0)
    (event,) = _events(client, "calibration_refused")
    assert isinstance(event["factor"], float) and event["factor"] > 1.16
    assert str(event["message"]).startswith("Ra0: the cold start reads 1.")
    assert "no cold winding of this motor reads that" in str(event["message"])
    assert event["ra0_ohm"] is None
    assert client.get("/api/v1/drives/m1").json()["motor"]["Ra0"] == 3.43
    assert not _events(client, "calibration")
    st = _calibration(client)
    assert st["state"] == "not_calibrated" and st["t"] == event["t"]
    assert str(st["reason"]).startswith("not calibrated — Ra0: the cold start reads 1.")


def test_a_drive_created_with_the_defaults_is_not_calibrated_by_its_first_run(
    client: TestClient,
) -> None:
    """Nothing says its motor was at ambient: a winding 25 K warm (10 % more resistance)
    would have been taken for Ra0 and read 25 K cold for ever. It is left alone, and the
    drive says why."""
    assert client.post("/api/v1/drives", json={"id": "m1"}).status_code == 201
    warm = _run(25.0)
    _stream(client, warm, time.time() - DURATION_S - 30.0)
    assert not _events(client, "calibration") and not _events(client, "calibration_refused")
    assert client.get("/api/v1/drives/m1").json()["motor"]["Ra0"] == 3.43
    st = _calibration(client)
    assert st["state"] == "not_calibrated" and st["t"] is None and st["factor"] is None
    assert str(st["reason"]).startswith("not calibrated — motor may have been warm")
    assert "standstill of 5.8 h" in str(st["reason"])


def test_an_admin_declares_the_motor_cold_a_gateway_may_not(
    client: TestClient, cold: Simulation
) -> None:
    assert client.post("/api/v1/drives", json=COLD).status_code == 201
    t0 = time.time() - 2 * DURATION_S - 60.0
    _stream(client, cold, t0)  # the new drive's calibration
    gateway = {"authorization": f"Bearer {make_token(client, 'gateway', 'm1')}"}
    assert client.post("/api/v1/drives/m1/cold", headers=gateway).status_code == 403
    r = client.post("/api/v1/drives/m1/cold")
    assert r.status_code == 202 and r.json() == {"drive_id": "m1", "calibration": "armed"}
    _stream(client, cold, t0 + DURATION_S + 10.0, first_seq=100)  # the same cold run again
    events = _events(client, "calibration")
    assert [e["reason"] for e in events] == ["new drive", "declared cold"]
    assert events[1]["factor"] == pytest.approx(1.0, abs=0.006)  # already calibrated
    assert client.post("/api/v1/drives/nope/cold").status_code == 404


def test_a_calibration_survives_a_restart_even_if_the_record_missed_it(
    tmp_path: Path, cold: Simulation
) -> None:
    url = f"sqlite:///{tmp_path / 'cal.db'}"
    with api_client(url) as c:
        authorized(c)
        c.post("/api/v1/drives", json=COLD)
        _stream(c, cold, time.time() - DURATION_S - 30.0)
        calibrated = c.get("/api/v1/drives/m1").json()["motor"]["Ra0"]
        store = c.app.state.store  # type: ignore[attr-defined]
        rec = store.get_drive("m1")
        # The crash window: the batch (and its checkpoint) committed, the record not updated.
        nameplate = {**rec.config, "motor": MotorParameters().model_dump()}
        store.update_drive(type(rec)(rec.id, nameplate, rec.created_at, rec.updated_at))
    with api_client(url) as c:
        authorized(c)
        assert c.get("/api/v1/drives/m1").json()["motor"]["Ra0"] == calibrated != 3.43


def test_a_restart_during_the_calibration_window_goes_on_with_it(
    tmp_path: Path, cold: Simulation
) -> None:
    """The service restarts 150 s into the new drive's first run; the gateway goes on
    where it was acknowledged. The window resumes from the checkpoint, and the drive is
    calibrated as it is without the restart."""
    t0 = time.time() - DURATION_S - 30.0
    half = cold.t.size // 2 // BATCH * BATCH
    first, rest = (dataclasses.replace(cold, t=cold.t[sl], va=cold.va[sl], ia=cold.ia[sl])
                   for sl in (slice(0, half), slice(half, None)))  # fmt: skip
    url = f"sqlite:///{tmp_path / 'cal.db'}"
    with api_client(url) as c:
        authorized(c)
        c.post("/api/v1/drives", json=COLD)
        _stream(c, first, t0)
        assert not _events(c, "calibration")
    with api_client(url) as c:
        authorized(c)
        _stream(c, rest, t0, first_seq=half // BATCH)
        (event,) = _events(c, "calibration")
    with api_client(f"sqlite:///{tmp_path / 'straight.db'}") as c:
        authorized(c)
        c.post("/api/v1/drives", json=COLD)
        _stream(c, cold, t0)
        (straight,) = _events(c, "calibration")
    assert event["factor"] == straight["factor"] and event["reason"] == "new drive"


def test_a_declared_cold_start_survives_a_restart_before_the_next_batch(
    tmp_path: Path, cold: Simulation
) -> None:
    """The admin declares the motor cold and the service restarts before any batch: the
    arm is in the checkpoint already, and the next run calibrates."""
    url = f"sqlite:///{tmp_path / 'declared.db'}"
    t0 = time.time() - 2 * DURATION_S - 60.0
    warm_run = dataclasses.replace(cold, t=cold.t[:BATCH], va=cold.va[:BATCH],
                                   ia=cold.ia[:BATCH])  # fmt: skip
    with api_client(url) as c:
        authorized(c)
        r = c.post("/api/v1/drives", json={"id": "m1", "cold_at_creation": False})
        assert r.status_code == 201
        _stream(c, warm_run, t0)  # no calibration: registered warm
        assert c.post("/api/v1/drives/m1/cold").status_code == 202
    with api_client(url) as c:
        authorized(c)
        _stream(c, cold, t0 + DURATION_S + 10.0, first_seq=100)
        events = _events(c, "calibration")
        assert [e["reason"] for e in events] == ["declared cold"]
        assert events[0]["factor"] == pytest.approx(1.06, abs=0.006)


def test_a_drive_restarted_before_its_first_batch_starts_as_a_new_one(
    tmp_path: Path, cold: Simulation
) -> None:
    """Drives registered, the service restarted (an update, a reboot), then the gateways
    connect: each drive starts as it would have without the restart, at ambient and
    calibrating from its first run, not hot (its history is not unknown: it has none).
    One registered warm and declared cold before the restart calibrates too, for the
    reason given, and the declaration is in its events."""
    url = f"sqlite:///{tmp_path / 'registered.db'}"
    t0 = time.time() - DURATION_S - 30.0
    first = {"seq": 0, "t0": t0, "dt": 0.001, "va": cold.va[:BATCH].tolist(),
             "ia": cold.ia[:BATCH].tolist()}  # fmt: skip
    with api_client(f"sqlite:///{tmp_path / 'straight.db'}") as c:
        authorized(c)
        c.post("/api/v1/drives", json=COLD)
        straight = c.post("/api/v1/drives/m1/samples", json=first).json()["estimate"]
    with api_client(url) as c:
        authorized(c)
        assert c.post("/api/v1/drives", json=COLD).status_code == 201
        r = c.post("/api/v1/drives", json={"id": "m2", "cold_at_creation": False})
        assert r.status_code == 201
        assert c.post("/api/v1/drives/m2/cold").status_code == 202
    with api_client(url) as c:
        authorized(c)
        r = c.post("/api/v1/drives/m1/samples", json=first)
        assert r.status_code == 200, r.text
        est = r.json()["estimate"]
        assert est["start"] == "new" == straight["start"]
        assert est["temperature_rise_k"] == straight["temperature_rise_k"]  # not 30 K hot
        rest = dataclasses.replace(cold, t=cold.t[BATCH:], va=cold.va[BATCH:],
                                   ia=cold.ia[BATCH:])  # fmt: skip
        _stream(c, rest, t0, first_seq=1)
        (event,) = _events(c, "calibration")
        assert event["reason"] == "new drive"
        assert event["factor"] == pytest.approx(1.06, abs=0.006)
        for k, lo in enumerate(range(0, cold.t.size, BATCH)):
            part = slice(lo, lo + BATCH)
            batch = {"seq": k, "t0": t0 + float(cold.t[lo]), "dt": 0.001,
                     "va": cold.va[part].tolist(), "ia": cold.ia[part].tolist()}  # fmt: skip
            assert c.post("/api/v1/drives/m2/samples", json=batch).status_code == 200
        now = time.time()
        r = c.get("/api/v1/drives/m2/events", params={"start": now - 86400, "end": now + 60})
        kinds = [(e["kind"], e.get("reason")) for e in r.json()]
        assert ("cold_declared", None) in kinds and ("calibration", "declared cold") in kinds


def test_a_declared_cold_start_not_stored_is_a_503_and_not_armed(client: TestClient) -> None:
    """A scale-out worker whose partition moved on holds a stale runtime: a batch after its
    last one is committed by the new owner. Declaring the drive cold there cannot be
    stored; the admin gets a 503 to retry (not "armed"), and nothing is armed or recorded.
    Here the later commit is made on the store directly."""
    r = client.post("/api/v1/drives", json={"id": "m1", "cold_at_creation": False})
    assert r.status_code == 201
    sim = _run(0.0)
    part = slice(0, BATCH)
    batch = {"seq": 0, "t0": time.time() - 60.0, "dt": 0.001, "va": sim.va[part].tolist(),
             "ia": sim.ia[part].tolist()}  # fmt: skip
    assert client.post("/api/v1/drives/m1/samples", json=batch).status_code == 200
    store = client.app.state.store  # type: ignore[attr-defined]
    _, snap = store.checkpoint("m1")
    store.commit_batch("m1", 1, [], snap)  # another process's commit of seq 1
    r = client.post("/api/v1/drives/m1/cold")
    assert r.status_code == 503 and "declare it cold again" in r.text
    assert client.app.state.fleet.runtime("m1").cold.armed_reason is None  # type: ignore[attr-defined]
    assert not _events(client, "cold_declared")
