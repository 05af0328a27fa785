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
import time
from pathlib import Path

import httpx2 as httpx
import numpy as np

from dcmonitor.service.store import HistoryRow, SqliteStore
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids = task / "children"
        if kids.exists():
            out += [int(k) for k in kids.read_text().split()]
    return out


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time of process ``pid``, its threads and its child processes
    (a sharded service's) so far, s (from /proc: the load generator's share is not in it)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    own = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return own + sum(cpu_seconds(k) for k in _children(pid))


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class Server:
    def __init__(self, db: Path, **extra_env: str) -> None:
        self.port = _free_port()
        env = os.environ | {"DCMONITOR_PORT": str(self.port),
                            "DCMONITOR_DATABASE_URL": f"sqlite:///{db}"} | extra_env  # fmt: skip
        exe = Path(sys.executable).parent / "dcmonitor"
        made = subprocess.run([str(exe), "token", "create", "--role", "admin"], env=env,
                              check=True, capture_output=True, text=True)  # fmt: skip
        self.token = made.stdout.strip().splitlines()[-1]  # the load generator writes as admin
        self.headers = {"authorization": f"Bearer {self.token}"}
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
                    self.proc.kill()  # not left running behind the failed start
                    self.proc.wait()
                    raise
                time.sleep(0.2)

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=30)


def load(server: Server, drives: list[str], transport: str, seconds: float,
         conns: int) -> dict[str, float]:  # fmt: skip
    """Run the load generator in its own process (its own GIL and core share)."""
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.loadgen", server.url, transport, ",".join(drives),
         str(seconds), str(conns)],
        check=True, capture_output=True, text=True,
        env=os.environ | {"DCMONITOR_TOKEN": server.token},
    )  # fmt: skip
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def history_query_ms(tmp: Path) -> float:
    db = tmp / "history.db"
    store = SqliteStore(db)
    from dcmonitor.service.store import DriveRecord

    store.create_drive(DriveRecord("h", {}, 1.0, 1.0))
    t = RECENT_EPOCH_S - 86_400.0 + np.arange(86_400.0)  # the last day: inside retention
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
        with httpx.Client(base_url=server.url, headers=server.headers) as c:
            for _ in range(20):
                t0 = time.perf_counter()
                r = c.get("/api/v1/drives/h/history", params=params)
                times.append(time.perf_counter() - t0)
                assert r.status_code == 200 and len(r.json()["t"]) == 1000, r.text
        return 1000.0 * float(np.median(times))
    finally:
        server.stop()


def _run(server: Server, transport: str, conns: int, n_drives: int,
         seconds: float) -> dict[str, float]:  # fmt: skip
    drives = [f"{transport}{k:04d}" for k in range(n_drives)]
    with httpx.Client(base_url=server.url, headers=server.headers) as c:
        for d in drives:
            assert c.post("/api/v1/drives", json={"id": d}).status_code == 201
    cpu0 = cpu_seconds(server.proc.pid)
    r = load(server, drives, transport, seconds, conns)
    cpu = cpu_seconds(server.proc.pid) - cpu0
    r["server_cpu_s"] = cpu
    r["samples_per_cpu_s"] = r["samples_per_s"] * r["wall_s"] / cpu if cpu else 0.0
    return r


def main(n_drives: int = 1000, seconds: float = 15.0) -> None:
    cores = os.cpu_count() or 1
    rows = []
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        # The default (a process per core) beside a single process, the same load.
        for workers in ("1", "0"):
            server = Server(tmp / f"ingest{workers}.db", DCMONITOR_WORKERS=workers)
            try:
                base = _rss_mb(server.proc.pid)
                idle = [f"idle{k:04d}" for k in range(n_drives)]
                with httpx.Client(base_url=server.url, headers=server.headers) as c:
                    for d in idle:
                        assert c.post("/api/v1/drives", json={"id": d}).status_code == 201
                if workers == "1":
                    per_drive_kb = (_rss_mb(server.proc.pid) - base) * 1024.0 / n_drives
                for transport, conns in (("http", 16), ("binary", 16), ("gateway", 4),
                                         ("ws", 16)):  # fmt: skip
                    where = "1 process" if workers == "1" else f"{cores} processes"
                    rows.append((transport, where,
                                 _run(server, transport, conns, n_drives, seconds)))  # fmt: skip
            finally:
                server.stop()
        hist = history_query_ms(tmp)
    labels = {"http": "HTTP, one drive per request", "gateway": "HTTP, 10 drives per request "
              "(a gateway)", "ws": "WebSocket, one connection per drive",
              "binary": "HTTP, one drive per request, binary"}  # fmt: skip
    print(f"{'ingest, ' + str(n_drives) + ' drives x 1 s batches':55s} {'samples/s':>14s}"
          f" {'p99 ack ms':>11s} {'per server CPU-s':>17s}")  # fmt: skip
    for transport, where, r in rows:
        label = f"{labels[transport]} ({where})"
        print(f"  {label:53s} {r['samples_per_s']:14,.0f} {r['p99_ms']:11.1f}"
              f" {r['samples_per_cpu_s']:17,.0f}")  # fmt: skip
    print(
        "  (goal: 2,000,000 samples/s with p99 <= 50 ms, both cores; the load generator "
        "shares them)"
    )
    print(
        f"{'history: 24 h at 1 s to 1000 points (median of 20)':55s} {hist:12.1f} ms  (goal < 50)"
    )
    print(f"{'server memory per idle drive (1 process)':55s} {per_drive_kb:12.0f} kB")


if __name__ == "__main__":
    main()
