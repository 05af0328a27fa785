"""Alarm webhooks end to end: a real `dcmonitor serve` notifying a local HTTP receiver that
fails, recovers, hangs and goes away, while a gateway streams.

Alarm changes are made on purpose: the drive's warning threshold is set below its
temperature rise (the next batch raises a warning), then above it (the next batch
clears it).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.webhooks.signing import verify
from dcmonitor.simulation.ripple_plant import synthetic_run
from serving import ServeProcess, authorized, free_port
from webhook_receiver import Receiver

RUN = synthetic_run(MotorParameters(), 120.0, noise_seed=7)
LOW = {"warning_rise_k": 0.05, "trip_rise_k": 100.0}  # below the rise: a warning
HIGH = {"warning_rise_k": 50.0, "trip_rise_k": 100.0}  # far above it: cleared
FAST_RETRIES = {"DCMONITOR_WEBHOOK_TIMEOUT_S": "1", "DCMONITOR_WEBHOOK_RETRY_BASE_S": "0.2",
                "DCMONITOR_WEBHOOK_RETRY_MAX_S": "0.5"}  # fmt: skip


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver()
    yield r
    r.close()


def wait_for(what: str, cond: Any, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


class Drive:
    """A drive of ``server`` streamed batch by batch, its alarm toggled on demand."""

    def __init__(self, server: ServeProcess, drive_id: str) -> None:
        self.server, self.id, self.seq = server, drive_id, 0
        r = server.http.post("/api/v1/drives", json={"id": drive_id, "limits": HIGH})
        assert r.status_code == 201, r.text
        self.stream(8)  # warm past the low threshold's rise

    def stream(self, n: int) -> list[float]:
        """``n`` batches; the ack latency of each, s."""
        lat = []
        for _ in range(n):
            t0 = time.perf_counter()
            r = self.server.http.post(f"/api/v1/drives/{self.id}/samples",
                                      json=RUN.batch(self.seq))  # fmt: skip
            lat.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
            self.seq += 1
        return lat

    def toggle(self, limits: dict[str, float]) -> None:
        """New thresholds, then a batch: one alarm change."""
        r = self.server.http.patch(f"/api/v1/drives/{self.id}", json={"limits": limits})
        assert r.status_code == 200, r.text
        self.stream(1)


def create_webhook(server: ServeProcess, url: str, **extra: Any) -> dict[str, Any]:
    r = server.http.post("/api/v1/webhooks", json={"url": url, **extra})
    assert r.status_code == 201, r.text
    return dict(r.json())


def log(server: ServeProcess, hook_id: str) -> list[dict[str, Any]]:
    r = server.http.get(f"/api/v1/webhooks/{hook_id}/deliveries")
    assert r.status_code == 200, r.text
    return list(reversed(r.json()))  # oldest first


def test_every_alarm_change_arrives_through_failure_a_hung_receiver_recovery_and_slowness(
    tmp_path: Path, receiver: Receiver
) -> None:
    server = ServeProcess(tmp_path / "hooks.db", **FAST_RETRIES).start()
    try:
        hook = create_webhook(server, receiver.url, label="maintenance")
        assert hook["secret"].startswith("whsec_") and "secret" not in server.http.get(
            f"/api/v1/webhooks/{hook['id']}").json()  # shown once  # fmt: skip
        drive = Drive(server, "mill1")
        receiver.mode = "fail"
        drive.toggle(LOW)  # raised
        wait_for("three failed attempts", lambda: len(receiver.requests) >= 3)
        receiver.mode = "hang"
        wait_for("a hung attempt", lambda: receiver.hanging >= 1)
        # While the receiver holds the delivery, ingest goes on at its pace and the
        # alarm changes keep being committed (each with its delivery).
        lat = drive.stream(10)
        for limits in (HIGH, LOW, HIGH, LOW, HIGH):
            drive.toggle(limits)
        lat += drive.stream(5)
        assert receiver.hanging >= 1  # all of that happened with the delivery stuck
        wait_for("an attempt timed out and retried", lambda: receiver.hung >= 2)
        print(f"ingest while the receiver hung: {len(lat)} acks, slowest {1000 * max(lat):.0f} ms")
        receiver.mode = "ok"
        receiver.release()
        wait_for("all delivered", lambda: [d["status"] for d in log(server, hook["id"])]
                 == ["delivered"] * 6)  # fmt: skip
        # Recovered, then slow, but within the 1 s timeout: delivered at the first attempt.
        receiver.delay_s = 0.6
        drive.toggle(LOW)
        drive.toggle(HIGH)
        wait_for("the slow ones", lambda: [d["status"] for d in log(server, hook["id"])]
                 == ["delivered"] * 8)  # fmt: skip
        deliveries = log(server, hook["id"])
        for d in deliveries[6:]:
            (a,) = d["attempts"]
            assert a["status"] == 204 and a["duration_s"] >= 0.6
        assert [d["event"] for d in deliveries] == ["alarm.raised", "alarm.cleared"] * 4
        first = deliveries[0]
        statuses = [a["status"] for a in first["attempts"]]
        assert statuses[:3] == [500, 500, 500] and statuses[-1] == 204
        assert any(a["status"] is None and "no answer" in a["error"] for a in first["attempts"]), (
            first["attempts"]
        )
        # The receiver: each change under its own key, a retry only ever repeating one,
        # the bodies identical, every signature good, and first seen in the changes' order.
        got = receiver.by_key()
        assert set(got) == {d["key"] for d in deliveries}
        assert all(len(set(bodies)) == 1 for bodies in got.values())
        for headers, body, at in receiver.requests:
            assert verify(hook["secret"], headers["x-dcmonitor-signature"], body, now=at)
        seen = list(dict.fromkeys(h["idempotency-key"] for h, _, _ in receiver.requests))
        assert seen == [d["key"] for d in deliveries]
        payload = json.loads(got[deliveries[1]["key"]][0])
        assert payload["type"] == "alarm.cleared" and payload["drive_id"] == "mill1"
        assert payload["alarm"]["kind"] == "temperature" and payload["alarm"]["unit"] == "K"
        alarms = server.http.get("/api/v1/alarms", params={"drive_id": "mill1"}).json()
        assert len(alarms) == 4 and all(a["cleared_at"] is not None for a in alarms)
        # The attempts, counted for Prometheus (and the Grafana dashboard) by outcome.
        text = server.http.get("/metrics").text
        metrics = dict(line.rsplit(" ", 1) for line in text.splitlines()
                       if line.startswith("dcmonitor_webhook_attempts_total"))  # fmt: skip
        attempts = sum(len(d["attempts"]) for d in deliveries)
        assert float(metrics['dcmonitor_webhook_attempts_total{outcome="delivered"}']) == 8
        assert (
            float(metrics['dcmonitor_webhook_attempts_total{outcome="retrying"}']) == attempts - 8
        )
    finally:
        server.close()


def test_a_pending_delivery_survives_a_kill_and_arrives_after_the_restart(tmp_path: Path) -> None:
    port = free_port()  # nobody listens yet: every attempt is refused
    server = ServeProcess(tmp_path / "restart.db", **FAST_RETRIES).start()
    try:
        hook = create_webhook(server, f"http://127.0.0.1:{port}/hook", kinds=["temperature"],
                              levels=["warning", "trip"])  # fmt: skip
        drive = Drive(server, "crane1")
        drive.toggle(LOW)  # raised: wanted
        drive.toggle(HIGH)  # cleared: not asked for
        wait_for("failed attempts", lambda: len(log(server, hook["id"])[0]["attempts"]) >= 2)
        before = log(server, hook["id"])
        assert len(before) == 1 and before[0]["status"] == "pending"
        assert all("ConnectError" in a["error"] for a in before[0]["attempts"])
        server.kill()
        receiver = Receiver(port)
        try:
            server.start()
            wait_for("delivered after the restart",
                     lambda: log(server, hook["id"])[0]["status"] == "delivered")  # fmt: skip
            assert list(receiver.by_key()) == [before[0]["key"]]
        finally:
            receiver.close()
    finally:
        server.close()


def test_a_webhook_of_one_drive_and_a_test_delivery(tmp_path: Path, receiver: Receiver) -> None:
    server = ServeProcess(tmp_path / "one.db", **FAST_RETRIES).start()
    try:
        a, b = Drive(server, "a1"), Drive(server, "b1")
        hook = create_webhook(server, receiver.url, drive_id="b1")
        a.toggle(LOW)
        b.toggle(LOW)
        wait_for("b's raise", lambda: len(receiver.requests) == 1)
        r = server.http.post(f"/api/v1/webhooks/{hook['id']}/test")
        assert r.status_code == 202
        wait_for("the test", lambda: len(receiver.requests) == 2)
        bodies = [json.loads(body) for _, body, _ in receiver.requests]
        assert bodies[0]["drive_id"] == "b1" and bodies[1]["type"] == "test"
        time.sleep(1.0)  # nothing else comes (a1's alarm is not this webhook's)
        assert len(receiver.requests) == 2
    finally:
        server.close()


def test_bad_webhook_requests_name_the_field_and_change_nothing(client: TestClient) -> None:
    client.post("/api/v1/drives", json={"id": "m1"})
    bad = [({"url": "ftp://x/y"}, "url"), ({"url": "http://"}, "url"), ({}, "url"),
           ({"url": "http://h/x", "drive_id": "nope"}, "drive_id"),
           ({"url": "http://h/x", "kinds": ["heat"]}, "kinds"),
           ({"url": "http://h/x", "levels": ["alarm"]}, "levels"),
           ({"url": "http://h/x", "secret": "short"}, "secret"),
           ({"url": "http://h/x", "colour": "red"}, "colour")]  # fmt: skip
    for body, field in bad:
        r = client.post("/api/v1/webhooks", json=body)
        assert r.status_code == 422, (body, r.text)
        assert field in json.dumps(r.json()["detail"]), (body, r.text)
    assert client.get("/api/v1/webhooks").json() == []
    made = client.post("/api/v1/webhooks", json={"url": "https://h/x", "drive_id": "m1"}).json()
    path = f"/api/v1/webhooks/{made['id']}"
    for patch, field in (({"url": None}, "url"), ({"kinds": ["x"]}, "kinds"),
                         ({"drive_id": "m1"}, "drive_id")):  # fmt: skip
        r = client.patch(path, json=patch)
        assert r.status_code == 422 and field in r.text, (patch, r.text)
    assert client.get(path).json()["url"] == "https://h/x"
    r = client.patch(path, json={"enabled": False, "levels": ["trip", "trip"]})
    assert r.status_code == 200 and r.json()["levels"] == ["trip"] and not r.json()["enabled"]
    assert client.get("/api/v1/webhooks/wh_000000000000").status_code == 404
    assert client.get("/api/v1/webhooks/nonsense").status_code == 422
    assert client.delete(path).status_code == 204 and client.get(path).status_code == 404
    viewer = authorized(client, "viewer")
    assert viewer.get("/api/v1/webhooks").status_code == 403
