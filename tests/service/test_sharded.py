"""`dcmonitor serve` on two cores: two processes sharing the drives by their ids' hash.

The kernel hands each new connection to either process, so every request here goes over
a fresh connection, many times: whichever process answers, it must answer as the single
process would (the batches of a drive applied once and in order by its owner, its
estimate, its commands, the fleet's counters, refusals that change nothing).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx2 as httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.batch import BINARY_MEDIA_TYPE, Batch, encode_binary
from dcmonitor.service.shards.cores import usable_cores
from dcmonitor.service.shards.mesh import shard_of
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S, synthetic_run
from serving import ServeProcess, pg_schema

T0 = RECENT_EPOCH_S
#: Drive ids of both processes (their hash decides), four each.
DRIVES = sorted(
    [d for d in (f"s{k}" for k in range(40)) if shard_of(d, 2) == 0][:4]
    + [d for d in (f"s{k}" for k in range(40)) if shard_of(d, 2) == 1][:4]
)
RUN = synthetic_run(MotorParameters(), 8.0, noise_seed=5)
TRIES = 6  # fresh connections per check: both processes answer some (1 - 2 * 0.5**6)


@pytest.fixture
def sharded(tmp_path: Path) -> Iterator[ServeProcess]:
    server = ServeProcess(tmp_path / "sharded.db", DCMONITOR_WORKERS="2").start()
    yield server
    server.close()


def fresh(server: ServeProcess) -> httpx.Client:
    """A client on a new connection (the kernel picks the process)."""
    return httpx.Client(base_url=server.url, headers=server.headers, timeout=30)


def call(server: ServeProcess, method: str, path: str, **kw: Any) -> httpx.Response:
    with fresh(server) as c:
        return c.request(method, path, **kw)


def create_drives(server: ServeProcess) -> None:
    for d in DRIVES:
        assert call(server, "POST", "/api/v1/drives", json={"id": d}).status_code == 201


def batch(seq: int, drive: str | None = None) -> dict[str, Any]:
    sl = slice(seq * 1000, (seq + 1) * 1000)
    out = {"seq": seq, "t0": T0 + RUN.t[sl][0], "dt": 0.001, "va": RUN.va[sl].tolist(),
           "ia": RUN.ia[sl].tolist()}  # fmt: skip
    return out if drive is None else {"drive_id": drive, **out}


def binary(seq: int) -> bytes:
    sl = slice(seq * 1000, (seq + 1) * 1000)
    return encode_binary(Batch(seq, T0 + RUN.t[sl][0], 0.001, RUN.va[sl], RUN.ia[sl]))


def children(pid: int) -> list[int]:
    return [int(k) for k in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def counter(text: str, name: str) -> float:
    return sum(float(line.rsplit(" ", 1)[1]) for line in text.splitlines()
               if line.startswith(name))  # fmt: skip


def ingest_every_way(server: ServeProcess, seqs: range) -> dict[str, dict[str, Any]]:
    """Batches ``seqs`` of every drive: JSON, binary, a gateway's multi-drive body and a
    WebSocket in turn, each over a fresh connection; the last ack's estimate by drive."""
    last: dict[str, dict[str, Any]] = {}
    for seq in seqs:
        way = seq % 4
        if way == 2:  # one gateway body with every drive's batch
            r = call(server, "POST", "/api/v1/samples", json=[batch(seq, d) for d in DRIVES])
            assert r.status_code == 200, r.text
            for ack in r.json():
                assert ack["accepted"], ack
                last[ack["drive_id"]] = ack["estimate"]
            continue
        for d in DRIVES:
            if way == 3:
                with connect(f"{server.ws_url}/api/v1/drives/{d}/stream",
                             additional_headers=server.headers) as ws:  # fmt: skip
                    ws.send(json.dumps(batch(seq)))
                    assert json.loads(ws.recv()) == {"seq": seq, "accepted": True,
                                                     "duplicate": False}  # fmt: skip
                last[d] = call(server, "GET", f"/api/v1/drives/{d}/estimate").json()
                continue
            if way == 0:
                r = call(server, "POST", f"/api/v1/drives/{d}/samples", json=batch(seq))
            else:
                r = call(server, "POST", f"/api/v1/drives/{d}/samples", content=binary(seq),
                         headers={"content-type": BINARY_MEDIA_TYPE})  # fmt: skip
            assert r.status_code == 200 and r.json()["accepted"], r.text
            last[d] = r.json()["estimate"]
    return last


def test_every_process_answers_for_every_drive(sharded: ServeProcess, tmp_path: Path) -> None:
    assert sharded.proc is not None and len(children(sharded.proc.pid)) == 2
    for d in DRIVES:
        assert call(sharded, "POST", "/api/v1/drives", json={"id": d}).status_code == 201
        for _ in range(TRIES):  # created on one process, known at once to the other
            assert call(sharded, "GET", f"/api/v1/drives/{d}").status_code == 200
    last = ingest_every_way(sharded, range(8))
    # The same run through the single process: the same estimates, bit for bit.
    single = ServeProcess(tmp_path / "single.db", DCMONITOR_WORKERS="1").start()
    try:
        create_drives(single)
        expected = ingest_every_way(single, range(8))
    finally:
        single.close()
    for d in DRIVES:
        assert last[d] == expected[d]
        for _ in range(TRIES):
            assert call(sharded, "GET", f"/api/v1/drives/{d}/estimate").json() == last[d]
    for _ in range(TRIES):  # the whole service's counters, whichever process answers
        text = call(sharded, "GET", "/metrics").text
        assert counter(text, "dcmonitor_samples_ingested_total") == 8 * 1000 * len(DRIVES)
        assert counter(text, "dcmonitor_batches_ingested_total") == 8 * len(DRIVES)
        assert counter(text, 'dcmonitor_batches_ingested_total{transport="ws"}') == 2 * len(DRIVES)
        assert counter(text, "dcmonitor_ingest_latency_seconds_count") == 8 * len(DRIVES)
        temps = [line for line in text.splitlines()
                 if line.startswith("dcmonitor_armature_temperature_celsius{")]  # fmt: skip
        assert len(temps) == len(DRIVES)  # every drive's gauge, fresh within 0.05 s
    # A retry is a duplicate, whichever process it reaches.
    for d in DRIVES:
        r = call(sharded, "POST", f"/api/v1/drives/{d}/samples", json=batch(7))
        assert r.status_code == 200 and r.json()["duplicate"], r.text


@pytest.mark.parametrize("store", ["sqlite", "postgresql"])
def test_the_default_is_a_process_per_usable_core(tmp_path: Path, store: str) -> None:
    """`dcmonitor serve` without DCMONITOR_WORKERS: one process per core it may use (two
    here), sharing the drives as above, on either store (docker compose's is PostgreSQL)."""
    with contextlib.ExitStack() as stack:
        env = {"DCMONITOR_WORKERS": ""}
        if store == "postgresql":
            env["DCMONITOR_DATABASE_URL"] = stack.enter_context(pg_schema())
        server = ServeProcess(tmp_path / "default.db", **env).start()
        stack.callback(server.close)
        _default_serves(server)


def _default_serves(server: ServeProcess) -> None:
    assert "DCMONITOR_WORKERS" not in server.env
    assert server.proc is not None
    assert len(children(server.proc.pid)) == usable_cores() == 2
    create_drives(server)
    last = ingest_every_way(server, range(4))
    text = call(server, "GET", "/metrics").text
    assert counter(text, "dcmonitor_batches_ingested_total") == 4 * len(DRIVES)
    for d in DRIVES:
        assert call(server, "GET", f"/api/v1/drives/{d}/estimate").json() == last[d]


def test_a_refused_gateway_body_changes_nothing_on_either_process(sharded: ServeProcess) -> None:
    create_drives(sharded)
    ingest_every_way(sharded, range(2))
    for bad in DRIVES:  # each drive's batch in turn goes back in time: the whole body refused
        body = [batch(2, d) for d in DRIVES]
        body[DRIVES.index(bad)] = batch(0, bad) | {"seq": 2}
        r = call(sharded, "POST", "/api/v1/samples", json=body)
        assert r.status_code == 409 and "t0" in r.json()["detail"], r.text
    r = call(sharded, "POST", "/api/v1/samples", json=[batch(2, d) for d in DRIVES])
    assert r.status_code == 200 and all(a["accepted"] for a in r.json()), r.text  # none applied
    r = call(sharded, "POST", f"/api/v1/drives/{DRIVES[0]}/samples", json=batch(3) | {"dt": -1})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "dt"]


def test_commands_reach_the_drives_process(sharded: ServeProcess) -> None:
    create_drives(sharded)
    ingest_every_way(sharded, range(2))
    for d in DRIVES:
        for _ in range(TRIES):  # the owner's raw buffer and last sample, from any process
            held = call(sharded, "GET", f"/api/v1/drives/{d}/commissioning/raw").json()
            assert held["start"] == T0 + RUN.t[0] and held["end"] == T0 + RUN.t[1999], held
            stats = call(sharded, "GET", f"/api/v1/drives/{d}/ingest").json()
            assert (stats["last_seq"], stats["last_t"]) == (1, T0 + RUN.t[1999])
        r = call(sharded, "PATCH", f"/api/v1/drives/{d}", json={"ambient_c": 31.5})
        assert r.status_code == 200 and r.json()["ambient_c"] == 31.5, r.text
        bad = call(sharded, "PATCH", f"/api/v1/drives/{d}", json={"limits": {"trip_rise_k": -1}})
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][0] == "body", bad.text
        for _ in range(TRIES):
            assert call(sharded, "GET", f"/api/v1/drives/{d}").json()["ambient_c"] == 31.5
        wave = call(sharded, "GET", f"/api/v1/drives/{d}/waveform").json()
        assert len(wave["t"]) == len(wave["ia_hat"]) > 100
        assert np.allclose(wave["ia"][-10:], RUN.ia[1990:2000])
        r = call(sharded, "POST", f"/api/v1/drives/{d}/cold")
        assert r.status_code == 202
    # The reconfigured estimator goes on from its thermal memory: the next batch applies.
    ingest_every_way(sharded, range(2, 3))
    for d in DRIVES:
        assert call(sharded, "DELETE", f"/api/v1/drives/{d}").status_code == 204
        for _ in range(TRIES):
            assert call(sharded, "GET", f"/api/v1/drives/{d}/estimate").status_code == 404
            r = call(sharded, "POST", f"/api/v1/drives/{d}/samples", json=batch(3))
            assert r.status_code == 404, r.text
    assert call(sharded, "GET", "/api/v1/drives").json() == []


def _gone(pids: list[int]) -> bool:
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            continue
        if state != "Z":
            return False
    return True


def _refused(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), 1).close()
    except ConnectionRefusedError:
        return True
    return False


def _until(what: Callable[[], bool], why: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not what():
        assert time.monotonic() < deadline, why
        time.sleep(0.05)


def _killed_then_restarted(server: ServeProcess, victim: int | None) -> None:
    """SIGKILL for the supervisor (``victim`` None) or one of its processes; every
    process is gone after it, then the service is started again on its file."""
    assert server.proc is not None
    kids = children(server.proc.pid)
    os.kill(server.proc.pid if victim is None else kids[victim], signal.SIGKILL)
    code = server.proc.wait(timeout=40)
    assert code != 0  # killed, or stopped whole because one of its processes died
    _until(lambda: _gone(kids), "a process outlived its supervisor")
    _until(lambda: _refused(server.port), "the port is still served")
    server.proc = None
    server.stop()
    server.start()  # what a service manager does


@pytest.mark.parametrize("victim", [None, 1], ids=["supervisor", "one process"])
def test_killed_the_service_stops_whole_and_resumes(sharded: ServeProcess,
                                                    victim: int | None) -> None:  # fmt: skip
    create_drives(sharded)
    last = ingest_every_way(sharded, range(3))
    _killed_then_restarted(sharded, victim)
    for d in DRIVES:  # every acknowledged batch is there, and the drives go on
        for _ in range(3):
            assert call(sharded, "GET", f"/api/v1/drives/{d}/estimate").json()["t"] == last[d]["t"]
    # With no batch since the restart, each process knows every drive's restored estimate:
    # the live snapshot a browser gets, and the fleet's forecasts, from either process.
    for _ in range(TRIES):
        with connect(f"{sharded.ws_url}/api/v1/live", additional_headers=sharded.headers) as ws:
            first = json.loads(ws.recv())
        assert {e["drive_id"]: e["t"] for e in first["estimates"]} == {
            d: last[d]["t"] for d in DRIVES
        }
        forecasts = call(sharded, "GET", "/api/v1/forecasts", params={"window_s": 60}).json()
        assert sorted(f["drive_id"] for f in forecasts) == DRIVES
    ingest_every_way(sharded, range(3, 4))
