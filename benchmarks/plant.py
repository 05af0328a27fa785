"""Reaching the plant: OPC UA update latency and cost, and webhook delivery latency.

A real `dcmonitor serve` (SQLite) gets ``N_DRIVES`` drives streaming 1 s batches in real
time (each sent once its last sample's interval has ended, as a gateway does). Measured:
- OPC UA: an asyncua client subscribed (Sign & Encrypt, 100 ms publishing interval) to
  every drive's ``temperature_c``; the lag from a batch's last sample time to the data
  change at the client, and the server's CPU with the OPC UA server on and off;
- webhooks: alarm changes made on purpose (a threshold set below, then above the rise),
  the lag from the batch's ack to the receiver, with a receiver that answers at once and
  with one that fails the first attempt of each delivery.
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC
from pathlib import Path
from typing import Any

import httpx2 as httpx
import numpy as np
from asyncua import Client, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from cryptography.x509.oid import ExtendedKeyUsageOID

from benchmarks.ingest import cpu_seconds
from benchmarks.loadgen import payload

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from serving import ServeProcess, free_port  # noqa: E402
from webhook_receiver import Receiver  # noqa: E402

N_DRIVES = 200
SECONDS = 20.0


def _stream(server: ServeProcess, drives: list[str], seconds: float, stop: threading.Event,
            sent: dict[tuple[str, float], float]) -> None:  # fmt: skip
    """Every drive a 1 s batch each second, stamped to end now."""
    va, ia = payload()
    body_tail = b'"va":' + va + b',"ia":' + ia + b"}"
    start = time.time()
    seq = 0

    def post(c: httpx.Client, d: str, s: int, t0: float) -> None:
        head = f'{{"seq":{s},"t0":{t0:.6f},"dt":0.001,'.encode()
        r = c.post(f"/api/v1/drives/{d}/samples", content=head + body_tail,
                   headers={"content-type": "application/json"})  # fmt: skip
        assert r.status_code == 200, r.text
        sent[(d, round(t0 + 0.999, 6))] = time.time()

    clients = [httpx.Client(base_url=server.url, headers=server.headers, timeout=30)
               for _ in range(8)]  # fmt: skip
    with ThreadPoolExecutor(8) as ex:
        while not stop.is_set() and time.time() - start < seconds:
            tick = start + seq + 1.0
            time.sleep(max(0.0, tick - time.time()))
            t0 = tick - 1.0 + 0.001
            list(
                ex.map(
                    lambda k, s=seq, t=t0: post(clients[k % 8], drives[k], s, t), range(len(drives))
                )
            )
            seq += 1
    for c in clients:
        c.close()


def _client_cert(tmp: Path) -> tuple[Path, Path]:
    key, cert = tmp / "ck.pem", tmp / "cc.der"
    asyncio.run(setup_self_signed_certificate(key, cert, "urn:dcmonitor:bench", "localhost",
                                              [ExtendedKeyUsageOID.CLIENT_AUTH],
                                              {"commonName": "bench"}))  # fmt: skip
    return key, cert


def opcua(tmp: Path) -> dict[str, float]:
    url = f"opc.tcp://127.0.0.1:{free_port()}/dcmonitor"
    server = ServeProcess(tmp / "ua.db", DCMONITOR_OPCUA_URL=url,
                          DCMONITOR_OPCUA_CERT_DIR=str(tmp / "ua")).start()  # fmt: skip
    drives = [f"ua{k:04d}" for k in range(N_DRIVES)]
    for d in drives:
        assert server.http.post("/api/v1/drives", json={"id": d}).status_code == 201
    viewer = server.token("viewer")
    key, cert = _client_cert(tmp)
    sent: dict[tuple[str, float], float] = {}  # (drive, last sample time) -> acked at
    by_node = {f"drives/{d}/temperature_c": d for d in drives}
    seen: list[tuple[str, float, float]] = []

    class Handler:
        def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
            dv = data.monitored_item.Value
            if dv.StatusCode.is_good() and dv.SourceTimestamp is not None:
                src = dv.SourceTimestamp.replace(tzinfo=UTC).timestamp()
                seen.append((by_node[node.nodeid.Identifier], src, time.time()))

    async def run() -> float:
        c = Client(url, timeout=30)
        c.application_uri = "urn:dcmonitor:bench"
        await c.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key),
                             mode=ua.MessageSecurityMode.SignAndEncrypt)  # fmt: skip
        c.set_user(viewer.split("_")[1])
        c.set_password(viewer)
        async with c:
            ns = await c.get_namespace_index("urn:dcmonitor:drives")
            nodes = [c.get_node(ua.NodeId(f"drives/{d}/temperature_c", ns)) for d in drives]
            # The server follows new drives within a sweep, later on a busy machine (a
            # fixed 2 s wait once subscribed before the nodes were there: no updates).
            deadline = time.monotonic() + 60.0
            while True:
                try:
                    await nodes[-1].read_browse_name()
                    break
                except ua.UaStatusCodeError:
                    if time.monotonic() > deadline:
                        raise RuntimeError("OPC UA: the drives' nodes never appeared") from None
                    await asyncio.sleep(0.2)
            sub = await c.create_subscription(100, Handler())
            await sub.subscribe_data_change(nodes)
            stop = threading.Event()
            cpu0 = cpu_seconds(server.proc.pid)  # type: ignore[union-attr]
            t0 = time.monotonic()
            await asyncio.to_thread(_stream, server, drives, SECONDS, stop, sent)
            cpu = cpu_seconds(server.proc.pid) - cpu0  # type: ignore[union-attr]
            await asyncio.sleep(1.0)
            return cpu / (time.monotonic() - t0 - 1.0)

    try:
        cpu_on = asyncio.run(run())
    finally:
        server.close()
    # The same load without the OPC UA server.
    plain = ServeProcess(tmp / "plain.db").start()
    try:
        for d in drives:
            assert plain.http.post("/api/v1/drives", json={"id": d}).status_code == 201
        cpu0 = cpu_seconds(plain.proc.pid)  # type: ignore[union-attr]
        t0 = time.monotonic()
        _stream(plain, drives, SECONDS, threading.Event(), {})
        cpu_off = (cpu_seconds(plain.proc.pid) - cpu0) / (time.monotonic() - t0)  # type: ignore[union-attr]
    finally:
        plain.close()
    if len(seen) <= N_DRIVES:
        raise RuntimeError(f"OPC UA: {len(seen)} data changes for {N_DRIVES} drives, none "
                           "after the first values")  # fmt: skip
    from_sample = np.array([at - src for _, src, at in seen[N_DRIVES:]])
    from_ack = np.array([at - sent[(d, round(src, 6))] for d, src, at in seen[N_DRIVES:]
                         if (d, round(src, 6)) in sent])  # fmt: skip
    return {"updates": float(from_sample.size), "median_ms": 1000 * float(np.median(from_sample)),
            "p99_ms": 1000 * float(np.percentile(from_sample, 99)),
            "ack_median_ms": 1000 * float(np.median(from_ack)),
            "ack_p99_ms": 1000 * float(np.percentile(from_ack, 99)), "cpu_on": cpu_on,
            "cpu_off": cpu_off}  # fmt: skip


def webhooks(tmp: Path, fail_first: bool) -> dict[str, float]:
    server = ServeProcess(tmp / f"hooks{int(fail_first)}.db",
                          DCMONITOR_WEBHOOK_RETRY_BASE_S="1").start()  # fmt: skip
    receiver = Receiver()
    receiver.fail_attempts = 1 if fail_first else 0
    try:
        server.http.post("/api/v1/webhooks", json={"url": receiver.url})
        low = {"warning_rise_k": 0.05, "trip_rise_k": 100.0}
        high = {"warning_rise_k": 50.0, "trip_rise_k": 100.0}
        assert (
            server.http.post("/api/v1/drives", json={"id": "m", "limits": high}).status_code == 201
        )
        va, ia = payload()
        start = time.time() - 600.0
        acked: dict[float, float] = {}  # the batch's estimate time -> when it was acked
        n_changes = 20
        for seq in range(8 + n_changes):
            if seq >= 8:
                r = server.http.patch("/api/v1/drives/m",
                                      json={"limits": low if seq % 2 == 0 else high})  # fmt: skip
                assert r.status_code == 200
            body = (f'{{"seq":{seq},"t0":{start + seq + 0.001:.6f},"dt":0.001,"va":'.encode()
                    + va + b',"ia":' + ia + b"}")  # fmt: skip
            r = server.http.post("/api/v1/drives/m/samples", content=body,
                                 headers={"content-type": "application/json"})  # fmt: skip
            assert r.status_code == 200, r.text
            acked[r.json()["estimate"]["t"]] = time.time()
            time.sleep(0.3 if not fail_first else 2.5)  # one change in flight at a time

        def temperature() -> dict[str, tuple[float, float]]:
            """Key -> (alarm time, last request's arrival) of the temperature changes (the
            start from rest may raise and clear a current alarm too)."""
            out = {}
            for _, body, at in receiver.requests:
                p = json.loads(body)
                if p.get("alarm", {}).get("kind") == "temperature":
                    out[p["id"]] = (p["t"], at)
            return out

        deadline = time.time() + 30
        while len(temperature()) < n_changes:
            assert time.time() < deadline, "not all delivered"
            time.sleep(0.05)
        lags = [at - acked[t] for t, at in temperature().values()]
        return {"changes": float(n_changes), "requests": float(len(receiver.requests)),
                "median_ms": 1000 * statistics.median(lags),
                "max_ms": 1000 * max(lags)}  # fmt: skip
    finally:
        receiver.close()
        server.close()


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        u = opcua(tmp)
        print(
            f"OPC UA, {N_DRIVES} drives x 1 s batches in real time, one client subscribed to "
            "every drive's temperature_c (Sign & Encrypt, 100 ms publishing interval):"
        )
        print(
            f"  last sample to data change at the client: median {u['median_ms']:.0f} ms, "
            f"p99 {u['p99_ms']:.0f} ms ({u['updates']:.0f} updates); from the batch's ack: "
            f"median {u['ack_median_ms']:.0f} ms, p99 {u['ack_p99_ms']:.0f} ms"
        )
        print(
            f"  server CPU: {u['cpu_on']:.2f} CPU-s/s with the OPC UA server, "
            f"{u['cpu_off']:.2f} without"
        )
        for fail_first in (False, True):
            w = webhooks(tmp, fail_first)
            what = "receiver fails each first attempt" if fail_first else "receiver answers"
            print(
                f"webhooks, {what}: {w['changes']:.0f} alarm changes, {w['requests']:.0f} "
                f"requests; batch ack to delivered: median {w['median_ms']:.0f} ms, "
                f"max {w['max_ms']:.0f} ms"
            )


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
