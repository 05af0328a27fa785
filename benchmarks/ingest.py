"""Ingest throughput of a running service: N drives x 1 kHz over HTTP batches and WebSocket.

Starts `dcmonitor serve` on a fresh SQLite file, creates the drives, and lets
client threads send 1 s batches (1000 interval means) as fast as the server
acknowledges them. Reports sustained samples/s and p99 ack latency per
transport, the history query time (24 h at 1 s down to 1000 points) and the
server's memory per drive. Client and server share this machine's 2 cores.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import httpx2 as httpx
import numpy as np
from websockets.sync.client import connect

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.store import HistoryRow, SqliteStore
from dcmonitor.simulation.ripple_plant import synthetic_run

BATCH = 1000  # samples per batch: 1 s at 1 kHz


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class Server:
    def __init__(self, db: Path) -> None:
        self.port = _free_port()
        env = os.environ | {"DCMONITOR_PORT": str(self.port),
                            "DCMONITOR_DATABASE_URL": f"sqlite:///{db}"}  # fmt: skip
        exe = Path(sys.executable).parent / "dcmonitor"
        self.proc = subprocess.Popen([str(exe), "serve"], env=env, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)  # fmt: skip
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 60
        while True:
            try:
                httpx.get(self.url + "/api/v1/drives", timeout=1)
                return
            except httpx.HTTPError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise
                time.sleep(0.2)

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=30)


def _payloads() -> tuple[str, str]:
    run = synthetic_run(MotorParameters(), 1.0, noise_seed=1)
    return json.dumps(run.va.round(4).tolist()), json.dumps(run.ia.round(5).tolist())


def _body(seq: int, t0: float, va: str, ia: str) -> str:
    return f'{{"seq":{seq},"t0":{t0:.6f},"dt":0.001,"va":{va},"ia":{ia}}}'


def load(server: Server, drives: list[str], transport: str, seconds: float,
         threads: int) -> tuple[float, float, int]:  # fmt: skip
    """(samples/s, p99 latency ms, batches) over ``seconds`` with ``threads`` clients."""
    va, ia = _payloads()
    latencies: list[float] = []
    done = [0]
    lock = threading.Lock()
    stop_at = time.monotonic() + seconds
    t_base = 1_700_000_000.0

    def worker(mine: list[str]) -> None:
        seqs = dict.fromkeys(mine, 0)
        lat: list[float] = []
        if transport == "http":
            with httpx.Client(base_url=server.url, timeout=30) as c:
                while time.monotonic() < stop_at:
                    for d in mine:
                        s = seqs[d]
                        t0 = time.perf_counter()
                        r = c.post(f"/api/v1/drives/{d}/samples",
                                   content=_body(s, t_base + s + 0.001, va, ia),
                                   headers={"content-type": "application/json"})  # fmt: skip
                        lat.append(time.perf_counter() - t0)
                        assert r.status_code == 200, r.text
                        seqs[d] = s + 1
        else:
            ws_url = server.url.replace("http://", "ws://")
            with ExitStack() as stack:
                conns = {d: stack.enter_context(connect(f"{ws_url}/api/v1/drives/{d}/stream",
                                                        max_size=None))
                         for d in mine}  # fmt: skip
                while time.monotonic() < stop_at:
                    for d, ws in conns.items():
                        s = seqs[d]
                        t0 = time.perf_counter()
                        ws.send(_body(s, t_base + s + 0.001, va, ia))
                        ack = json.loads(ws.recv())
                        lat.append(time.perf_counter() - t0)
                        assert ack.get("accepted"), ack
                        seqs[d] = s + 1
        with lock:
            latencies.extend(lat)
            done[0] += sum(seqs.values())

    groups = [drives[k::threads] for k in range(threads)]
    t0 = time.perf_counter()
    ths = [threading.Thread(target=worker, args=(g,)) for g in groups]
    for th in ths:
        th.start()
    for th in ths:
        th.join()
    wall = time.perf_counter() - t0
    return done[0] * BATCH / wall, 1000.0 * float(np.percentile(latencies, 99)), done[0]


def history_query_ms(tmp: Path) -> float:
    db = tmp / "history.db"
    store = SqliteStore(db)
    from dcmonitor.service.store import DriveRecord

    store.create_drive(DriveRecord("h", {}, 1.0, 1.0))
    t = 1_700_000_000.0 + np.arange(86_400.0)
    rows = [HistoryRow(float(x), 60.0, 40.0, 86.0, 7.7, True) for x in t]
    from dcmonitor.estimation.estimator import DriveEstimator

    snap = DriveEstimator().snapshot()
    for k in range(0, len(rows), 3600):
        store.commit_batch("h", k, rows[k : k + 3600], snap)
    store.close()
    # The service reads the same file; the drive needs a config to be served.
    import sqlite3

    conn = sqlite3.connect(db)
    conn.execute("UPDATE drives SET config = ? WHERE id = 'h'", ('{"name": "h"}',))
    conn.commit()
    conn.close()
    server = Server(db)
    try:
        params = {"start": t[0], "end": t[-1], "max_points": 1000}
        times = []
        with httpx.Client(base_url=server.url) as c:
            for _ in range(20):
                t0 = time.perf_counter()
                r = c.get("/api/v1/drives/h/history", params=params)
                times.append(time.perf_counter() - t0)
                assert r.status_code == 200 and len(r.json()["t"]) == 1000, r.text
        return 1000.0 * float(np.median(times))
    finally:
        server.stop()


def main(n_drives: int = 200, seconds: float = 15.0) -> None:
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        server = Server(tmp / "ingest.db")
        try:
            base = _rss_mb(server.proc.pid)
            drives = [f"d{k:04d}" for k in range(n_drives)]
            with httpx.Client(base_url=server.url) as c:
                for d in drives:
                    assert c.post("/api/v1/drives", json={"id": d}).status_code == 201
            per_drive_kb = (_rss_mb(server.proc.pid) - base) * 1024.0 / n_drives
            rows = []
            for transport, threads in (("http", 8), ("ws", 8)):
                rate, p99, batches = load(server, drives, transport, seconds, threads)
                rows.append((transport, rate, p99, batches))
                drives = [f"{d}" for d in drives]
                # WebSocket continues each drive's seq after HTTP: start from new drives.
                if transport == "http":
                    drives = [f"w{k:04d}" for k in range(n_drives)]
                    with httpx.Client(base_url=server.url) as c:
                        for d in drives:
                            c.post("/api/v1/drives", json={"id": d})
        finally:
            server.stop()
        hist = history_query_ms(tmp)
    print(f"{'ingest, ' + str(n_drives) + ' drives':55s} {'samples/s':>14s} {'p99 ack ms':>11s}")
    for transport, rate, p99, _ in rows:
        print(f"  {transport:53s} {rate:14,.0f} {p99:11.1f}")
    print(
        f"  (goal: 1,000,000 samples/s; 1000 drives at 1 kHz; {n_drives} drives at "
        f"{rows[0][1] / n_drives:,.0f} Hz each over HTTP)"
    )
    print(
        f"{'history: 24 h at 1 s to 1000 points (median of 20)':55s} {hist:12.1f} ms  (goal < 50)"
    )
    print(f"{'server memory per idle drive':55s} {per_drive_kb:12.0f} kB")


if __name__ == "__main__":
    main()
