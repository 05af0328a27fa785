"""MQTT ingest against the local Mosquitto (127.0.0.1:1883) and a real server process:
the same validation, idempotency and token rules as HTTP, one ack per batch."""

from __future__ import annotations

import json
import queue
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun, synthetic_run
from serving import ServeProcess

BROKER = ("127.0.0.1", 1883)


@pytest.fixture(params=["1", ""], ids=["one-process", "default-per-core"])
def served(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[tuple[ServeProcess, str]]:
    """The service with MQTT ingest: one process, and the default (a process per core: the
    first subscribes, and hands each batch of the other's drives to it)."""
    prefix = f"dcm-test-{uuid.uuid4().hex[:8]}"  # a topic tree of this test's own
    server = ServeProcess(tmp_path / "mqtt.db", DCMONITOR_MQTT_URL="mqtt://127.0.0.1:1883",
                          DCMONITOR_MQTT_TOPIC=f"{prefix}/+/samples",
                          DCMONITOR_WORKERS=request.param).start()  # fmt: skip
    try:
        yield server, prefix
    finally:
        server.close()


class Gateway:
    """A gateway on the broker: publishes batches with its token, collects the acks."""

    def __init__(self, prefix: str, drive: str) -> None:
        self.acks: queue.Queue[dict[str, Any]] = queue.Queue()
        self.topic = f"{prefix}/{drive}/samples"
        self.c = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
        self.c.on_message = lambda _c, _u, m: self.acks.put(json.loads(m.payload))
        self.c.connect(*BROKER)
        self.c.subscribe(f"{prefix}/{drive}/acks", qos=1)
        self.c.loop_start()
        time.sleep(0.3)

    def send(self, body: Any, token: str | None) -> dict[str, Any]:
        props = Properties(PacketTypes.PUBLISH)
        if token:
            props.UserProperty = [("authorization", f"Bearer {token}")]
        payload = body if isinstance(body, bytes) else json.dumps(body).encode()
        self.c.publish(self.topic, payload, qos=1, properties=props).wait_for_publish(5)
        return self.acks.get(timeout=20)

    def close(self) -> None:
        self.c.loop_stop()
        self.c.disconnect()


@pytest.fixture(scope="module")
def run() -> SyntheticRun:
    return synthetic_run(MotorParameters(), 4.0, noise_seed=31)


def test_batches_over_mqtt_follow_the_same_rules(
    served: tuple[ServeProcess, str], run: SyntheticRun
) -> None:
    server, prefix = served
    server.http.post("/api/v1/drives", json={"id": "m1"})
    server.http.post("/api/v1/drives", json={"id": "m2"})
    token = server.token("gateway", "m1")
    gw = Gateway(prefix, "m1")
    try:
        for seq in range(3):
            assert gw.send(run.batch(seq), token) == {"seq": seq, "accepted": True,
                                                       "duplicate": False}  # fmt: skip
        assert gw.send(run.batch(2), token)["duplicate"] is True  # redelivered: not twice
        assert gw.send(run.batch(3), None)["status"] == 401
        bad = gw.send(run.batch(3) | {"dt": 0}, token)
        assert bad["status"] == 422 and bad["detail"][0]["loc"] == ["dt"]
        assert gw.send(b"{not json", token)["status"] == 422
        assert gw.send(run.batch(0) | {"seq": 7}, token)["status"] == 409  # back in time
    finally:
        gw.close()
    other = Gateway(prefix, "m2")
    try:
        assert other.send(run.batch(0), token)["status"] == 403  # m1's token, m2's topic
    finally:
        other.close()
    stats = server.http.get("/api/v1/drives/m1/ingest").json()
    assert (stats["last_seq"], stats["batches"], stats["samples"]) == (2, 3, 3000)
    est = server.http.get("/api/v1/drives/m1/estimate").json()
    assert est["speed_rad_s"] > 10.0
    assert server.http.get("/api/v1/drives/m2/ingest").json()["batches"] == 0


def test_a_burst_of_batches_is_applied_in_order_per_drive_and_none_lost(
    served: tuple[ServeProcess, str], run: SyntheticRun
) -> None:
    """Published back to back for several drives without waiting for acks (QoS 1): every
    batch is acknowledged once, each drive's in the order sent, and applied exactly once."""
    server, prefix = served
    drives = [f"b{k}" for k in range(6)]
    for d in drives:
        server.http.post("/api/v1/drives", json={"id": d})
    token = server.token("gateway", *drives)
    acks: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
    c = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    c.on_message = lambda _c, _u, m: acks.put((m.topic.split("/")[1], json.loads(m.payload)))
    c.connect(*BROKER)
    c.subscribe(f"{prefix}/+/acks", qos=1)
    c.loop_start()
    time.sleep(0.3)
    props = Properties(PacketTypes.PUBLISH)
    props.UserProperty = [("authorization", f"Bearer {token}")]
    n = 4
    try:
        sent = [c.publish(f"{prefix}/{d}/samples", json.dumps(run.batch(seq, n=500)).encode(),
                          qos=1, properties=props)
                for seq in range(n) for d in drives]  # fmt: skip
        for info in sent:
            info.wait_for_publish(10)
        got: dict[str, list[int]] = {d: [] for d in drives}
        for _ in range(n * len(drives)):
            drive, ack = acks.get(timeout=30)
            assert ack["accepted"] is True and ack["duplicate"] is False, ack
            got[drive].append(ack["seq"])
    finally:
        c.loop_stop()
        c.disconnect()
    assert got == {d: list(range(n)) for d in drives}
    for d in drives:
        stats = server.http.get(f"/api/v1/drives/{d}/ingest").json()
        assert (stats["last_seq"], stats["batches"], stats["samples"]) == (n - 1, n, n * 500)
