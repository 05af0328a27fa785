"""Waveform, alarms and live push through the API."""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from websockets.sync.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S, SyntheticRun, synthetic_run
from serving import ServeProcess

T0 = RECENT_EPOCH_S


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(MotorParameters(), 10.0, noise_seed=5)


def test_waveform_is_the_last_200_ms_with_the_filtered_current(
    client: TestClient, run: SyntheticRun
) -> None:
    client.post("/api/v1/drives", json={"id": "m1"})
    for seq in range(3):
        client.post("/api/v1/drives/m1/samples", json=run.batch(seq, n=150))
    w = client.get("/api/v1/drives/m1/waveform").json()
    assert len(w["t"]) == 200  # spans the last two batches of 150 samples
    np.testing.assert_allclose(w["t"][-1], T0 + run.t[449])
    np.testing.assert_allclose(w["ia"], run.ia[250:450])
    np.testing.assert_allclose(w["va"], run.va[250:450])
    assert np.sqrt(np.mean((np.array(w["ia_hat"]) - run.ia[250:450]) ** 2)) < 0.5


def test_alarm_raised_listed_and_acknowledged(client: TestClient, run: SyntheticRun) -> None:
    limits = {"warning_rise_k": 0.05, "trip_rise_k": 100.0}  # warms past 0.05 K in seconds
    client.post("/api/v1/drives", json={"id": "m1", "limits": limits})
    for seq in range(10):
        client.post("/api/v1/drives/m1/samples", json=run.batch(seq))
    est = client.get("/api/v1/drives/m1/estimate").json()
    assert est["alarm"] == "warning"
    active = client.get("/api/v1/alarms", params={"active": True}).json()
    temp = [a for a in active if a["kind"] == "temperature"]
    assert len(temp) == 1 and temp[0]["level"] == "warning" and temp[0]["threshold"] == 0.05
    assert temp[0]["acked_by"] is None
    ack = client.post(f"/api/v1/alarms/{temp[0]['id']}/ack", json={"by": "shift lead"}).json()
    assert ack["acked_by"] == "shift lead" and ack["acked_at"] > 0
    assert client.post("/api/v1/alarms/999/ack", json={"by": "x"}).status_code == 404
    assert client.post(f"/api/v1/alarms/{temp[0]['id']}/ack", json={}).status_code == 422


def test_live_pushes_subscribed_drives_only(live_server: ServeProcess, run: SyntheticRun) -> None:
    for d in ("a", "b"):
        live_server.http.post("/api/v1/drives", json={"id": d})
    ws_url = live_server.ws_url + "/api/v1/live?drives=a"
    got: list[dict[str, object]] = []
    with connect(ws_url, additional_headers=live_server.headers) as ws:
        ready = threading.Event()

        def post() -> None:
            ready.wait(5)
            for seq in range(4):
                for d in ("a", "b"):
                    live_server.http.post(f"/api/v1/drives/{d}/samples", json=run.batch(seq))

        th = threading.Thread(target=post)
        th.start()
        ready.set()
        th.join()
        last_t = live_server.http.get("/api/v1/drives/a/estimate").json()["t"]
        while not got or got[-1]["t"] < last_t:
            msg = json.loads(ws.recv(timeout=20))
            assert msg["type"] == "estimates"
            got.extend(msg["estimates"])
    assert {m["drive_id"] for m in got} == {"a"}
    times = [m["t"] for m in got]
    assert times == sorted(times) and len(set(times)) == len(times)


def test_live_coalesces_a_burst_into_few_messages(
    live_server: ServeProcess, run: SyntheticRun
) -> None:
    """20 batches of one drive posted at once reach a browser as a couple of messages
    (one per live interval) holding the newest estimate, not as 20 messages."""
    live_server.http.post("/api/v1/drives", json={"id": "a"})
    ws_url = live_server.ws_url + "/api/v1/live"
    with connect(ws_url, additional_headers=live_server.headers) as ws:
        first = json.loads(ws.recv(timeout=20))
        assert abs(first.pop("server_time") - time.time()) < 5  # epoch s
        assert first == {"type": "estimates", "estimates": [], "alarms_changed": True}
        t0 = time.monotonic()
        url = "/api/v1/drives/a/samples"
        acks = [live_server.http.post(url, json=run.batch(seq, n=500)).json() for seq in range(20)]
        burst_s = time.monotonic() - t0
        messages: list[dict[str, Any]] = []
        while not messages or messages[-1]["estimates"][-1]["t"] < acks[-1]["estimate"]["t"]:
            messages.append(json.loads(ws.recv(timeout=20)))
    assert all(len(m["estimates"]) == 1 for m in messages)
    assert messages[-1]["estimates"][0] == acks[-1]["estimate"]
    assert len(messages) <= 2 + burst_s / 0.5  # the default live interval, s


def test_live_estimates_carry_the_temperature_standard_deviation(
    live_server: ServeProcess, run: SyntheticRun
) -> None:
    """In the pushed updates and in the first message's snapshot, as the REST estimate."""
    live_server.http.post("/api/v1/drives", json={"id": "a"})
    ws_url = live_server.ws_url + "/api/v1/live?drives=a"
    with connect(ws_url, additional_headers=live_server.headers) as ws:
        assert json.loads(ws.recv(timeout=20))["estimates"] == []
        acks = [live_server.http.post("/api/v1/drives/a/samples", json=run.batch(seq)).json()
                for seq in range(3)]  # fmt: skip
        pushed: list[dict[str, Any]] = []
        while not pushed or pushed[-1]["t"] < acks[-1]["estimate"]["t"]:
            pushed.extend(json.loads(ws.recv(timeout=20))["estimates"])
    sd = [e["temperature_sd_k"] for e in pushed]
    assert all(s > 0.0 for s in sd) and sd == sorted(sd, reverse=True)  # current flows
    assert sd[-1] == acks[-1]["estimate"]["temperature_sd_k"]
    rest = live_server.http.get("/api/v1/drives/a/estimate").json()
    with connect(ws_url, additional_headers=live_server.headers) as ws:
        (snapshot,) = json.loads(ws.recv(timeout=20))["estimates"]
    assert snapshot["temperature_sd_k"] == rest["temperature_sd_k"] == sd[-1]
