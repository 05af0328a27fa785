"""Implausible samples through the service: the estimate's data_quality, the data events,
the history's implausible_fraction, the metrics and the live push.

A smooth-ripple drive runs 40 s; its current channel freezes from 15 s to 25 s (finite
samples below any clip: accepted at ingest, then flagged by the estimator)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families
from websockets.sync.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S, SyntheticRun, synthetic_run
from dcmonitor.simulation.sensor_faults import SensorFault, inject
from serving import ServeProcess

T0 = RECENT_EPOCH_S
FAULT = (15.0, 25.0)  # s after T0


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    healthy = synthetic_run(MotorParameters(), 40.0, noise_seed=7)
    va, ia = inject(healthy.t, healthy.va, healthy.ia, SensorFault("frozen", *FAULT))
    return SyntheticRun(healthy.t, va, ia, healthy.truth)


def _post(http: Any, run: SyntheticRun, seqs: range, drive: str = "m1") -> list[dict[str, Any]]:
    acks = []
    for seq in seqs:
        r = http.post(f"/api/v1/drives/{drive}/samples", json=run.batch(seq, t0_s=T0))
        assert r.status_code == 200, r.text
        acks.append(r.json())
    return acks


def _plausible(client: TestClient) -> float:
    text = client.get("/metrics").text
    (fam,) = [
        f for f in text_string_to_metric_families(text) if f.name == "dcmonitor_data_plausible"
    ]
    return fam.samples[0].value


def test_a_frozen_current_is_flagged_held_recorded_and_cleared(
    client: TestClient, run: SyntheticRun
) -> None:
    client.post("/api/v1/drives", json={"id": "m1"})
    _post(client, run, range(15))
    est = client.get("/api/v1/drives/m1/estimate").json()
    assert est["data_quality"] == {"plausible": True, "reason": None, "checks": [],
                                   "since": None, "flagged_at": None, "held": False}  # fmt: skip
    assert est["observable"] is True and _plausible(client) == 1.0
    good = est
    acks = _post(client, run, range(15, 24))
    est = client.get("/api/v1/drives/m1/estimate").json()
    assert acks[-1]["estimate"] == est  # the ack carries it too
    dq = est["data_quality"]
    assert dq["plausible"] is False and dq["held"] is True
    assert dq["reason"] == "current frozen" and "frozen" in dq["checks"]
    assert T0 + 14.0 < dq["since"] < T0 + FAULT[0] < dq["flagged_at"] < T0 + FAULT[0] + 5.0
    assert est["observable"] is False  # the temperature is a prediction
    assert abs(est["speed_rad_s"] - good["speed_rad_s"]) < 1.0  # held, not run away
    assert abs(est["temperature_rise_k"] - good["temperature_rise_k"]) < 0.5
    assert _plausible(client) == 0.0
    _post(client, run, range(24, 40))
    est = client.get("/api/v1/drives/m1/estimate").json()
    assert est["data_quality"]["plausible"] is True and est["observable"] is True
    assert _plausible(client) == 1.0

    events = client.get("/api/v1/drives/m1/events", params={"start": T0}).json()
    kinds = [e["kind"] for e in events]
    assert kinds == ["data_implausible", "data_plausible"]
    start, end = events
    assert start["t"] == start["flagged_at"] == dq["flagged_at"] and start["since"] == dq["since"]
    assert start["reason"] == "current frozen" and "frozen" in start["checks"]
    assert end["since"] == dq["since"] and end["flagged_at"] == dq["flagged_at"]
    assert T0 + FAULT[1] < end["t"] < T0 + FAULT[1] + 5.0
    assert end["duration_s"] == pytest.approx(end["t"] - end["since"])

    h = client.get("/api/v1/drives/m1/history",
                   params={"start": T0, "end": T0 + 41, "max_points": 100}).json()  # fmt: skip
    t = np.array(h["t"]) - T0
    frac = np.array(h["implausible_fraction"], dtype=float)
    assert np.all(frac[t <= FAULT[0]] == 0.0) and np.all(frac[t >= 30.0] == 0.0)
    assert np.all(frac[(t >= 18.0) & (t <= 25.0)] == 1.0)
    obs = np.array(h["observable_fraction"])
    assert np.all(obs[(t >= 18.0) & (t <= 25.0)] == 0.0)  # held rows count as predictions
    csv = client.get("/api/v1/drives/m1/history",
                     params={"start": T0, "end": T0 + 41, "format": "csv"}).text  # fmt: skip
    assert csv.splitlines()[0].split(",")[-1] == "implausible_fraction"


def test_implausible_samples_are_still_accepted_and_bad_ones_still_refused(
    client: TestClient, run: SyntheticRun
) -> None:
    client.post("/api/v1/drives", json={"id": "m1"})
    _post(client, run, range(20))  # frozen samples: finite, accepted, flagged
    bad = run.batch(20, t0_s=T0)
    bad["ia"] = bad["ia"][:-1] + [float("nan")]  # type: ignore[index, operator]
    r = client.post("/api/v1/drives/m1/samples", content=json.dumps(bad),  # NaN: not JSON
                    headers={"content-type": "application/json"})  # fmt: skip
    assert r.status_code == 422
    assert client.get("/api/v1/drives/m1/ingest").json()["batches"] == 20


def test_the_live_push_carries_the_flag(live_server: ServeProcess, run: SyntheticRun) -> None:
    live_server.http.post("/api/v1/drives", json={"id": "a"})
    ws_url = live_server.ws_url + "/api/v1/live?drives=a"
    with connect(ws_url, additional_headers=live_server.headers) as ws:
        assert json.loads(ws.recv(timeout=20))["estimates"] == []
        acks = _post(live_server.http, run, range(20), drive="a")
        pushed: list[dict[str, Any]] = []
        while not pushed or pushed[-1]["t"] < acks[-1]["estimate"]["t"]:
            pushed.extend(json.loads(ws.recv(timeout=20))["estimates"])
    last = pushed[-1]
    assert last == acks[-1]["estimate"]
    assert last["data_quality"]["plausible"] is False
    assert last["data_quality"]["reason"] == "current frozen"
    assert pushed[0]["data_quality"]["plausible"] is True  # before the fault
    with connect(ws_url, additional_headers=live_server.headers) as ws:
        (snapshot,) = json.loads(ws.recv(timeout=20))["estimates"]
    assert snapshot["data_quality"] == last["data_quality"]
