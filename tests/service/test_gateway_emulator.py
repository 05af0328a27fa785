"""The simulated fleet streams to a real server over both transports."""

from __future__ import annotations

import threading
import time

from dcmonitor.service.schemas import SampleBatch
from dcmonitor.simulation.gateway import GatewayEmulator, demo_fleet
from serving import ServeProcess


def test_demo_fleet_mixes_transports_and_duties() -> None:
    fleet = demo_fleet(6)
    assert [d.transport for d in fleet] == ["http", "ws"] * 3
    assert {d.id.split("-")[0] for d in fleet} == {
        "mill", "extruder", "hoist", "pump", "fan", "conveyor"}  # fmt: skip


def test_batches_are_valid_and_continue_in_time() -> None:
    em = GatewayEmulator("http://unused", demo_fleet(1)[0], threading.Event())
    a, b = (SampleBatch.model_validate(em.next_batch()) for _ in range(2))
    assert b.seq - a.seq == 1  # consecutive, from gateway time: a restart carries on
    assert len(a.va) == len(a.ia) == 500
    assert b.t0 - a.t0 == 0.5


def test_emulators_stream_over_http_and_websocket(live_server: ServeProcess) -> None:
    stop = threading.Event()
    drives = demo_fleet(2)  # one over HTTP, one over WebSocket
    ems = [GatewayEmulator(live_server.url, d, stop, token=live_server.admin_token) for d in drives]
    threads = [threading.Thread(target=em.run, daemon=True) for em in ems]
    for th in threads:
        th.start()
    time.sleep(4.0)
    stop.set()
    for th in threads:
        th.join(timeout=10)
    for d in drives:
        est = live_server.http.get(f"/api/v1/drives/{d.id}/estimate").json()
        assert est["drive_id"] == d.id
        assert est["t"] > time.time() - 10.0
        h = live_server.http.get(f"/api/v1/drives/{d.id}/history",
                      params={"start": time.time() - 60, "end": time.time()}).json()  # fmt: skip
        assert sum(h["n"]) >= 2  # seconds of history stored
