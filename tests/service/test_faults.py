"""Breaking things on purpose: SIGKILL during ingest, outages, invalid requests interleaved.

Real server processes on real SQLite files; gateways that retry what was not acknowledged.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import httpx2 as httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from websockets.sync.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S, SyntheticRun, synthetic_run
from serving import ServeProcess, api_client, authorized

N_BATCHES, BATCH = 60, 250  # per drive: 15 s at 1 kHz
PACE_S = 0.05  # between a gateway's batches: 3 s of sending at the least
#: Recent times: the service's retention would delete history from the distant past.
T_RECENT = time.time() - 120.0


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(MotorParameters(), N_BATCHES * BATCH / 1000.0, noise_seed=11)


class RetryingGateway(threading.Thread):
    """Sends batches 0..N-1 of one drive in order, each until it is acknowledged."""

    def __init__(self, server: ServeProcess, drive: str, run: SyntheticRun, ws: bool) -> None:
        super().__init__(daemon=True)
        self.server, self.drive, self.run_, self.ws = server, drive, run, ws
        self.acked: list[int] = []
        self.token = server.token("gateway", drive)

    def run(self) -> None:
        headers = {"authorization": f"Bearer {self.token}"}
        seq = 0
        deadline = time.monotonic() + 120
        while seq < N_BATCHES and time.monotonic() < deadline:
            batch = self.run_.batch(seq, n=BATCH, t0_s=T_RECENT)
            try:
                if self.ws:
                    url = f"{self.server.ws_url}/api/v1/drives/{self.drive}/stream"
                    with connect(url, additional_headers=headers, open_timeout=2) as ws:
                        while seq < N_BATCHES:
                            ws.send(json.dumps(self.run_.batch(seq, n=BATCH, t0_s=T_RECENT)))
                            ack = json.loads(ws.recv(timeout=5))
                            assert ack["seq"] == seq and "error" not in ack, ack
                            self.acked.append(seq)
                            seq += 1
                            time.sleep(PACE_S)
                else:
                    r = httpx.post(f"{self.server.url}/api/v1/drives/{self.drive}/samples",
                                   json=batch, headers=headers, timeout=5)  # fmt: skip
                    if r.status_code == 200:
                        self.acked.append(seq)
                        seq += 1
                        time.sleep(PACE_S)
                    else:
                        assert r.status_code >= 500, r.text  # a 4xx would be our bug
            except (httpx.TransportError, OSError, TimeoutError, ConnectionError):
                time.sleep(0.1)  # the server is down: retry the same batch
            except Exception as e:  # websockets' ConnectionClosed and friends
                if "ConnectionClosed" not in type(e).__name__ and "Invalid" not in type(e).__name__:
                    raise
                time.sleep(0.1)


def test_sigkill_during_ingest_loses_no_acknowledged_batch_and_applies_none_twice(
    tmp_path: Path, run: SyntheticRun
) -> None:
    server = ServeProcess(tmp_path / "chaos.db").start()
    drives = {"h1": False, "h2": False, "w1": True}  # id -> over WebSocket
    try:
        for d in drives:
            assert server.http.post("/api/v1/drives", json={"id": d}).status_code == 201
        gateways = [RetryingGateway(server, d, run, ws) for d, ws in drives.items()]
        for g in gateways:
            g.start()
        kills = 0
        while kills < 4:  # 0.5 s up each time: less than any gateway needs to finish
            time.sleep(0.5)
            assert all(g.is_alive() for g in gateways)
            server.kill()
            kills += 1
            time.sleep(0.3)
            server.start()
        for g in gateways:
            g.join(timeout=120)
        assert kills == 4
        for g in gateways:
            # Every batch was acknowledged once the gateway was through, in order ...
            assert g.acked == list(range(N_BATCHES)), g.drive
            stats = server.http.get(f"/api/v1/drives/{g.drive}/ingest").json()
            # ... and applied exactly once: counted in the same commit as its effect.
            assert (stats["last_seq"], stats["batches"], stats["samples"]) == (
                N_BATCHES - 1,
                N_BATCHES,
                N_BATCHES * BATCH,
            )
            events = server.http.get(f"/api/v1/drives/{g.drive}/events").json()
            assert [e for e in events if e["kind"] == "seq_gap"] == []
            h = server.http.get(f"/api/v1/drives/{g.drive}/history",
                                params={"start": T_RECENT, "end": T_RECENT + 60,
                                        "max_points": 10_000}).json()  # fmt: skip
            assert len(h["t"]) == N_BATCHES * BATCH // 1000  # one row per second, none twice
    finally:
        server.close()


def _feed(http: httpx.Client, drive: str, t0: float, va: Any, ia: Any, dt: float, seq0: int,
          n: int = 10_000) -> int:  # fmt: skip
    """Post ``va``, ``ia`` (V, A) from ``t0`` in batches of ``n``; the next seq."""
    seq = seq0
    for k in range(0, len(va), n):
        body = {"seq": seq, "t0": t0 + k * dt, "dt": dt, "va": va[k : k + n].tolist(),
                "ia": ia[k : k + n].tolist()}  # fmt: skip
        r = http.post(f"/api/v1/drives/{drive}/samples", json=body)
        assert r.status_code == 200, r.text
        seq += 1
    return seq


@pytest.mark.parametrize("outage_s", [600.0, 7200.0])
def test_thermal_memory_survives_sigkill_and_an_outage(tmp_path: Path, outage_s: float) -> None:
    """A drive heats and stops; the server is killed and stays down for the outage while the
    plant stands still; then the drive runs again. Its temperature must be within 1 K of a
    drive that was monitored all along (fed the standstill as samples of zero voltage and
    current at 25 Hz), on the same samples otherwise."""
    motor = MotorParameters(H=1500.0)  # heats by tens of kelvin in the 2 min run
    heat = synthetic_run(motor, 120.0, noise_seed=12)
    again = synthetic_run(motor, 20.0, noise_seed=13)
    rest_dt, n_stop = 0.04, 750  # 30 s of standstill seen by both before the kill
    t0 = time.time() - outage_s - 400.0
    t_stop = t0 + float(heat.t[-1]) + rest_dt
    server = ServeProcess(tmp_path / "memory.db").start()
    try:
        for d in ("kept", "killed"):
            server.http.post("/api/v1/drives", json={"id": d, "motor": motor.model_dump(),
                                                     "cold_at_creation": True})  # fmt: skip
            seq = _feed(server.http, d, t0, heat.va, heat.ia, 1e-3, 0)
            _feed(server.http, d, t_stop, np.zeros(n_stop), np.zeros(n_stop), rest_dt, seq)
        before = server.http.get("/api/v1/drives/killed/estimate").json()
        server.kill()  # no shutdown: the checkpoint of the last acknowledged batch is all
        server.start()
        restored = server.http.get("/api/v1/drives/killed/estimate").json()
        assert restored["start"] == "checkpoint" and restored["resumed"] is True
        assert restored["observable"] is False  # a model prediction until current flows
        assert restored["temperature_rise_k"] == before["temperature_rise_k"]
        # The reference saw the whole standstill; the killed drive saw nothing of it.
        t_out = t_stop + n_stop * rest_dt
        n_out = int(round(outage_s / rest_dt))
        seq = _feed(server.http, "kept", t_out, np.zeros(n_out), np.zeros(n_out), rest_dt, 1000)
        t_back = t_out + n_out * rest_dt
        # One batch back: the restored drive's downtime must have been propagated as
        # standstill (the kernel's generic gap rule alone is 0.5 K off here).
        _feed(server.http, "kept", t_back, again.va[:1000], again.ia[:1000], 1e-3, seq)
        _feed(server.http, "killed", t_back, again.va[:1000], again.ia[:1000], 1e-3, 1000)
        first_kept = server.http.get("/api/v1/drives/kept/estimate").json()
        first_killed = server.http.get("/api/v1/drives/killed/estimate").json()
        assert abs(first_killed["temperature_rise_k"] - first_kept["temperature_rise_k"]) < 0.3
        _feed(server.http, "kept", t_back + 1.0, again.va[1000:], again.ia[1000:], 1e-3, seq + 1)
        _feed(server.http, "killed", t_back + 1.0, again.va[1000:], again.ia[1000:], 1e-3, 1001)
        kept = server.http.get("/api/v1/drives/kept/estimate").json()
        killed = server.http.get("/api/v1/drives/killed/estimate").json()
        # ~14 K by the plant's truth (the instant stop of these samples is implausible, so
        # it is held, not read as a resistance jump)
        assert before["temperature_rise_k"] > 10.0
        assert abs(killed["temperature_rise_k"] - kept["temperature_rise_k"]) < 1.0
        assert killed["resumed"] is False and killed["observable"] is True
        events = server.http.get("/api/v1/drives/killed/events").json()
        # The drive created cold began its calibration with its first run: the outage ends
        # that window, refused (what the motor did meanwhile is unknown).
        assert [g["kind"] for g in events] == ["seq_gap", "time_gap", "calibration_refused"]
        assert events[1]["gap_s"] == pytest.approx(outage_s + rest_dt, abs=0.01)
        assert "gap of" in events[2]["message"] and events[2]["factor"] is None
    finally:
        server.close()


def _state(c: TestClient) -> dict[str, Any]:
    return {"estimate": c.get("/api/v1/drives/m1/estimate").json(),
            "ingest": c.get("/api/v1/drives/m1/ingest").json(),
            "history": c.get("/api/v1/drives/m1/history",
                             params={"start": RECENT_EPOCH_S,
                                     "end": RECENT_EPOCH_S + 100}).json(),
            "drive": {k: v for k, v in c.get("/api/v1/drives/m1").json().items()
                      if k not in ("created_at", "updated_at")}}  # fmt: skip


def test_invalid_requests_interleaved_change_nothing(tmp_path: Path, run: SyntheticRun) -> None:
    """A run with every kind of bad request between its batches ends exactly as a clean run."""
    states = []
    for name, bad in (("clean", False), ("noisy", True)):
        with api_client(f"sqlite:///{tmp_path / name}.db", max_batch_samples=5000) as c:
            authorized(c).post("/api/v1/drives", json={"id": "m1", "name": "mill 1"})
            for seq in range(10):
                good = run.batch(seq, n=BATCH)
                if bad:
                    for body, status in _bad_requests(good):
                        r = (c.post("/api/v1/drives/m1/samples", content=body,
                                    headers={"content-type": "application/json"})
                             if isinstance(body, str) else
                             c.post("/api/v1/drives/m1/samples", json=body))  # fmt: skip
                        assert r.status_code == status, (body if isinstance(body, str) else
                                                         list(body), r.text)  # fmt: skip
                        assert r.status_code < 500
                    assert c.post("/api/v1/drives/zz/samples", json=good).status_code == 404
                    assert c.patch("/api/v1/drives/m1", json={"name": "x" * 201}).status_code == 422
                    assert (
                        c.patch("/api/v1/drives/m1", json={"motor": {"Ra0": -1}}).status_code == 422
                    )
                    assert (
                        c.get("/api/v1/drives/m1/history", params={"max_points": 0}).status_code
                        == 422
                    )
                assert c.post("/api/v1/drives/m1/samples", json=good).json()["accepted"] is True
                if bad and seq > 0:  # the previous batch again (retried) and an older time
                    assert (
                        c.post("/api/v1/drives/m1/samples", json=run.batch(seq, n=BATCH)).json()[
                            "duplicate"
                        ]
                        is True
                    )
                    stale = run.batch(seq - 1, n=BATCH) | {"seq": seq + 1}
                    assert c.post("/api/v1/drives/m1/samples", json=stale).status_code == 409
            states.append(_state(c))
    assert states[0] == states[1]


def _bad_requests(good: dict[str, Any]) -> list[tuple[Any, int]]:
    text = json.dumps(good)
    return [
        (text.replace('"va": [', '"va": [NaN, ', 1).replace('"ia": [', '"ia": [0.0, ', 1), 422),
        (
            text.replace('"ia": [', '"ia": [Infinity, ', 1).replace('"va": [', '"va": [0.0, ', 1),
            422,
        ),
        (good | {"ia": good["ia"][:-1]}, 422),  # unequal lengths
        (good | {"va": [], "ia": []}, 422),  # empty
        (good | {"va": [1.0] * 6000, "ia": [1.0] * 6000}, 422),  # over max_batch_samples
        (good | {"dt": 0.0}, 422),
        (good | {"dt": -0.001}, 422),
        (good | {"dt": 5.0}, 422),  # absurd
        (good | {"seq": "one"}, 422),  # wrong type
        (good | {"va": ["x"] * len(good["va"])}, 422),
        (good | {"t0": time.time() + 86_400}, 422),  # far in the future
        (good | {"extra": 1}, 422),
        (good | {"va": [1e9] * len(good["va"])}, 422),  # out of range
        ('{"seq": 1, "t0": ', 422),  # malformed JSON
        ("[]", 422),
    ]
