"""Tokens and roles through the API and the command line, against real SQLite files and a
real server process (WebSockets, Origin, message size)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun, synthetic_run
from serving import ServeProcess, api_client, authorized, make_token


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(MotorParameters(), 3.0, noise_seed=8)


def _bearer(token: str) -> dict[str, str]:
    return {"authorization": f"Bearer {token}"}


def test_no_token_or_a_bad_one_is_401_and_reads_nothing(client: TestClient) -> None:
    assert client.post("/api/v1/drives", json={"id": "a"}).status_code == 201
    for headers in ({"authorization": ""}, _bearer("dcm_00000000_nope"), {"authorization": "x"}):
        r = client.get("/api/v1/drives/a/estimate", headers=headers)
        assert r.status_code == 401, headers
        assert r.headers["www-authenticate"] == "Bearer"
        assert "authorization" in r.json()["detail"]
    # An unknown drive is not told apart from a known one without a token.
    assert client.get("/api/v1/drives/zz", headers={"authorization": ""}).status_code == 401


def test_a_gateway_writes_and_reads_only_its_own_drives(
    client: TestClient, run: SyntheticRun
) -> None:
    for d in ("a", "b"):
        assert client.post("/api/v1/drives", json={"id": d}).status_code == 201
    gw = _bearer(make_token(client, "gateway", "a"))
    assert client.post("/api/v1/drives/a/samples", json=run.batch(0), headers=gw).status_code == 200
    r = client.post("/api/v1/drives/b/samples", json=run.batch(0), headers=gw)
    assert r.status_code == 403 and "drive 'b'" in r.json()["detail"]
    many = [run.batch(1) | {"drive_id": "a"}, run.batch(0) | {"drive_id": "b"}]
    assert client.post("/api/v1/samples", json=many, headers=gw).status_code == 403
    # Nothing of the refused list was applied: batch 1 of drive a is still new.
    again = client.post("/api/v1/drives/a/samples", json=run.batch(1), headers=gw).json()
    assert again["accepted"] is True
    assert [d["id"] for d in client.get("/api/v1/drives", headers=gw).json()] == ["a"]
    assert client.get("/api/v1/drives/b/estimate", headers=gw).status_code == 403
    assert client.patch("/api/v1/drives/a", json={"name": "x"}, headers=gw).status_code == 403
    assert client.get("/api/v1/alarms", headers=gw).status_code == 403
    assert client.get("/api/v1/alarms", params={"drive_id": "a"}, headers=gw).status_code == 200


def test_a_viewer_reads_and_acknowledges_but_configures_nothing(client: TestClient) -> None:
    assert client.post("/api/v1/drives", json={"id": "a"}).status_code == 201
    viewer = _bearer(make_token(client, "viewer"))
    assert client.get("/api/v1/drives", headers=viewer).status_code == 200
    assert client.get("/api/v1/whoami", headers=viewer).json()["role"] == "viewer"
    assert client.post("/api/v1/drives", json={"id": "c"}, headers=viewer).status_code == 403
    assert client.delete("/api/v1/drives/a", headers=viewer).status_code == 403
    r = client.post("/api/v1/drives/a/samples", json={"seq": 0}, headers=viewer)
    assert r.status_code == 403  # refused before the body is even looked at
    assert client.get("/api/v1/drives/a", headers=viewer).status_code == 200  # still there


def test_anonymous_read_is_off_unless_switched_on(db_url: str) -> None:
    with api_client(db_url, anonymous_read=True) as c:
        assert authorized(c).post("/api/v1/drives", json={"id": "a"}).status_code == 201
        anon = {"authorization": ""}
        assert c.get("/api/v1/drives", headers=anon).status_code == 200
        assert c.get("/api/v1/whoami", headers=anon).json() == {
            "token_id": None, "role": "anonymous", "drives": []}  # fmt: skip
        assert c.post("/api/v1/drives", json={"id": "b"}, headers=anon).status_code == 403
        r = c.post("/api/v1/alarms/1/ack", json={"by": "x"}, headers=anon)
        assert r.status_code == 403


def test_a_revoked_token_stops_working(db_url: str, tmp_path: Path) -> None:
    with api_client(db_url) as c:
        token = make_token(c, "viewer")
        assert c.get("/api/v1/drives", headers=_bearer(token)).status_code == 200
        assert c.app.state.store.revoke_token(token.split("_")[1], time.time())  # type: ignore[attr-defined]
        time.sleep(1.1)  # a checked token is trusted for 1 s
        assert c.get("/api/v1/drives", headers=_bearer(token)).status_code == 401


def test_the_rate_limit_answers_429_with_retry_after(db_url: str) -> None:
    with api_client(db_url, rate_limit_per_s=2.0, rate_limit_burst=3) as c:
        headers = _bearer(make_token(c, "viewer"))
        codes = [c.get("/api/v1/drives", headers=headers).status_code for _ in range(5)]
        assert codes[:3] == [200, 200, 200] and codes[3] == 429
        r = c.get("/api/v1/drives", headers=headers)
        assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
        other = _bearer(make_token(c, "viewer"))  # per token: another one is not limited
        assert c.get("/api/v1/drives", headers=other).status_code == 200


def test_bodies_are_json_within_the_size_limit(db_url: str, run: SyntheticRun) -> None:
    with api_client(db_url, max_body_bytes=30_000) as c:
        authorized(c).post("/api/v1/drives", json={"id": "a"})
        r = c.post("/api/v1/drives/a/samples", content=json.dumps(run.batch(0, n=200)),
                   headers={"content-type": "text/plain"})  # fmt: skip
        assert r.status_code == 415 and "content-type" in r.json()["detail"]
        big = c.post("/api/v1/drives/a/samples", json=run.batch(0, n=2000))
        assert big.status_code == 413
        future = run.batch(0, n=200) | {"t0": time.time() + 3600}
        r = c.post("/api/v1/drives/a/samples", json=future)
        assert r.status_code == 422 and r.json()["detail"].startswith("t0:")
        assert c.post("/api/v1/drives/a/samples", json=run.batch(0, n=200)).status_code == 200


def test_token_command_creates_lists_and_revokes(tmp_path: Path) -> None:
    server = ServeProcess(tmp_path / "t.db")  # not started: the command works on the file
    exe = str(Path(sys.executable).parent / "dcmonitor")
    out = subprocess.run([exe, "token", "create", "--role", "gateway", "--drive", "a",
                          "--drive", "b", "--label", "line 2"], env=server.env,
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    token = out.strip().splitlines()[-1]
    assert token.startswith("dcm_") and len(token) > 40 and token not in out.splitlines()[0]
    listed = subprocess.run([exe, "token", "list"], env=server.env, capture_output=True,
                            text=True, check=True).stdout  # fmt: skip
    token_id = token.split("_")[1]
    assert token_id in listed and "a,b" in listed and "line 2" in listed
    assert token not in listed and token.split("_")[2] not in listed  # never the secret
    bad = subprocess.run([exe, "token", "create", "--role", "gateway"], env=server.env,
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "drive" in bad.stderr
    assert subprocess.run([exe, "token", "revoke", token_id], env=server.env,
                          capture_output=True).returncode == 0  # fmt: skip
    again = subprocess.run([exe, "token", "revoke", token_id], env=server.env,
                           capture_output=True, text=True)  # fmt: skip
    assert again.returncode == 2 and "token_id" in again.stderr
    server.close()


def test_websockets_authenticate_check_origin_and_limit_message_size(
    tmp_path: Path, run: SyntheticRun
) -> None:
    server = ServeProcess(tmp_path / "ws.db", DCMONITOR_WS_MAX_MESSAGE_BYTES="50000").start()
    try:
        server.http.post("/api/v1/drives", json={"id": "a"})
        stream = server.ws_url + "/api/v1/drives/a/stream"
        with connect(stream) as ws:  # no token
            assert json.loads(ws.recv(timeout=10))["status"] == 401
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4401
        gw_b = _bearer(server.token("gateway", "b"))
        with connect(stream, additional_headers=gw_b) as ws:
            assert json.loads(ws.recv(timeout=10))["status"] == 403
        # A browser page of another site may not use a viewer's token.
        viewer = server.token("viewer")
        live = server.ws_url + "/api/v1/live"
        bearer = ["dcmonitor.bearer", viewer]  # as the browser sends it: not in the URL
        with pytest.raises(InvalidStatus) as refused:
            connect(live, origin="http://evil.example", subprotocols=bearer)  # type: ignore[arg-type]
        assert refused.value.response.status_code == 403
        with connect(live, origin=server.url, subprotocols=bearer) as ws:  # type: ignore[arg-type]
            assert ws.subprotocol == "dcmonitor.bearer"
            assert json.loads(ws.recv(timeout=10))["type"] == "estimates"
        with connect(server.ws_url + "/api/v1/live?drive=a",
                     additional_headers=server.headers) as ws:  # fmt: skip
            assert "drive" in json.loads(ws.recv(timeout=10))["error"]
        # An open socket follows its token: revoked, it is closed at its next batch.
        gw_token = server.token("gateway", "a")
        with connect(stream, additional_headers=_bearer(gw_token)) as ws:
            ws.send(json.dumps(run.batch(0, n=100)))
            assert json.loads(ws.recv(timeout=10))["accepted"] is True
            subprocess.run([str(Path(sys.executable).parent / "dcmonitor"), "token", "revoke",
                            gw_token.split("_")[1]], env=server.env, check=True)  # fmt: skip
            time.sleep(1.2)
            ws.send(json.dumps(run.batch(1, n=100)))
            assert json.loads(ws.recv(timeout=10))["status"] == 401
            with pytest.raises(ConnectionClosed):
                ws.recv(timeout=10)
        server_log = server.log_text()
        assert viewer not in server_log and gw_token not in server_log  # no token in the log
        gw_a = _bearer(server.token("gateway", "a"))
        with connect(stream, additional_headers=gw_a, max_size=None) as ws:
            ws.send(json.dumps(run.batch(2, n=200)))
            assert json.loads(ws.recv(timeout=10))["accepted"] is True
            ws.send(json.dumps(run.batch(0, n=3000) | {"seq": 9}))  # ~60 kB: over the limit
            with pytest.raises(ConnectionClosed) as too_big:
                ws.recv(timeout=10)
        assert too_big.value.rcvd is not None and too_big.value.rcvd.code == 1009
    finally:
        server.close()
