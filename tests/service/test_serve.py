"""`dcmonitor serve` as a real process: configuration from the environment, HTTP and WebSocket."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S, synthetic_run
from serving import ServeProcess

T0 = RECENT_EPOCH_S


def test_serve_reads_the_environment_and_answers(live_server: ServeProcess, tmp_path: Path) -> None:
    r = live_server.http.get("/api/v1/drives")
    assert r.status_code == 200 and r.json() == []
    assert live_server.http.get("/openapi.json").json()["info"]["title"] == "dcmonitor"
    assert (tmp_path / "live.db").exists()


def test_websocket_ingest_acks_each_batch_and_survives_a_bad_one(live_server: ServeProcess) -> None:
    assert live_server.http.post("/api/v1/drives", json={"id": "ws1"}).status_code == 201
    run = synthetic_run(MotorParameters(), 5.0, noise_seed=3)
    ws_url = live_server.ws_url + "/api/v1/drives/ws1/stream"
    with connect(ws_url, additional_headers=live_server.headers) as ws:
        for seq in range(5):
            sl = slice(seq * 1000, (seq + 1) * 1000)
            batch = {"seq": seq, "t0": T0 + run.t[sl][0], "dt": 0.001,
                     "va": run.va[sl].tolist(), "ia": run.ia[sl].tolist()}  # fmt: skip
            ws.send(json.dumps(batch))
            assert json.loads(ws.recv()) == {"seq": seq, "accepted": True, "duplicate": False}
            if seq == 2:
                ws.send(json.dumps(batch | {"dt": -1}))  # bad: the connection must survive
                err = json.loads(ws.recv())
                assert err["status"] == 422 and err["detail"][0]["loc"] == ["dt"]
                ws.send(json.dumps(batch))  # a retry of an applied seq
                assert json.loads(ws.recv()) == {"seq": 2, "accepted": False, "duplicate": True}
    est = live_server.http.get("/api/v1/drives/ws1/estimate").json()
    assert est["t"] == pytest.approx(T0 + 5.0)
    assert est["speed_rad_s"] == pytest.approx(run.truth[-1, 1], rel=0.02)


def test_websocket_to_an_unknown_drive_is_closed(live_server: ServeProcess) -> None:
    ws_url = live_server.ws_url + "/api/v1/drives/nope/stream"
    with connect(ws_url, additional_headers=live_server.headers) as ws:
        assert json.loads(ws.recv()) == {"error": "drive 'nope' not found", "status": 404}
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv()
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4404


def test_websocket_compression_is_off_unless_configured(live_server: ServeProcess,
                                                        tmp_path: Path) -> None:  # fmt: skip
    # The client offers permessage-deflate (websockets does by default): the service
    # declines it, since it costs server CPU on every batch; configured, it accepts.
    assert live_server.http.post("/api/v1/drives", json={"id": "z1"}).status_code == 201
    url = "/api/v1/drives/z1/stream"
    with connect(live_server.ws_url + url, additional_headers=live_server.headers) as ws:
        assert ws.response is not None
        assert "sec-websocket-extensions" not in ws.response.headers
    other = ServeProcess(tmp_path / "deflate.db", DCMONITOR_WS_DEFLATE="true").start()
    try:
        assert other.http.post("/api/v1/drives", json={"id": "z1"}).status_code == 201
        with connect(other.ws_url + url, additional_headers=other.headers) as ws:
            assert ws.response is not None
            assert "permessage-deflate" in ws.response.headers["sec-websocket-extensions"]
            ws.send(json.dumps({"seq": 0, "t0": T0, "dt": 0.001, "va": [1.0], "ia": [0.5]}))
            assert json.loads(ws.recv())["accepted"] is True
    finally:
        other.close()
