"""Scale-out throughput on this box: an ingest node and 1 or 2 workers on NATS JetStream.

Starts a nats-server of its own (file storage in a temporary folder), a fresh schema in
the local PostgreSQL (``DCMONITOR_BENCH_PG_URL``, default the test database), one
``dcmonitor serve`` ingest node and the workers, then lets the benchmark's load
generator send 1 s batches of 1000 samples for N drives over HTTP. Reports, per run:

- acknowledged samples/s and p99 ack (durable in the stream), and the node's samples
  per CPU-second;
- applied samples/s (committed to PostgreSQL by the workers during the run) and the
  workers' samples per CPU-second; the backlog left in the stream at the end;
- the CPU share of every role (node, workers, nats-server, PostgreSQL's processes).

Everything shares this machine's 2 cores, the load generator included: the figures say
what each role costs, not what a cluster of machines would reach.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import httpx2 as httpx

from benchmarks.ingest import cpu_seconds

PG_URL = os.environ.get("DCMONITOR_BENCH_PG_URL", "postgresql://postgres@127.0.0.1:5432/test")
NATS_SERVER = "/usr/sbin/nats-server"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _postgres_cpu_s() -> float:
    """CPU seconds so far of every PostgreSQL server process on this machine."""
    total = 0.0
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            if Path(f"/proc/{pid}/comm").read_text().strip() == "postgres":
                total += cpu_seconds(int(pid))
        except OSError:
            pass  # gone meanwhile
    return total


def _applied(pg_url: str) -> int:
    import psycopg

    with psycopg.connect(pg_url, autocommit=True) as c:
        row = c.execute("SELECT COALESCE(SUM(samples), 0) FROM checkpoints").fetchone()
    return int(row[0]) if row else 0


def one_run(n_drives: int, n_workers: int, seconds: float, conns: int) -> dict[str, float]:
    import psycopg

    schema = f"bench_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(PG_URL, autocommit=True) as c:
        c.execute(f"CREATE SCHEMA {schema}")
    pg_url = f"{PG_URL}?options=-csearch_path%3D{schema}"
    procs: list[subprocess.Popen[bytes]] = []
    # Removed after the processes stop: nats-server writes its files until then.
    store_dir = tempfile.TemporaryDirectory()
    try:
        with contextlib.nullcontext(store_dir.name) as tmp:
            nats_port, port = _free_port(), _free_port()
            nats = subprocess.Popen([NATS_SERVER, "-a", "127.0.0.1", "-p", str(nats_port), "-js",
                                     "-sd", tmp], stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)  # fmt: skip
            procs.append(nats)
            time.sleep(1.0)
            env = os.environ | {"DCMONITOR_DATABASE_URL": pg_url, "DCMONITOR_PORT": str(port),
                                "DCMONITOR_NATS_URL": f"nats://127.0.0.1:{nats_port}"}  # fmt: skip
            exe = str(Path(sys.executable).parent / "dcmonitor")
            token = subprocess.run([exe, "token", "create", "--role", "admin"], env=env,
                                   check=True, capture_output=True,
                                   text=True).stdout.strip().splitlines()[-1]  # fmt: skip
            node = subprocess.Popen([exe, "serve"], env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)  # fmt: skip
            procs.append(node)
            quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
            workers = [subprocess.Popen([exe, "worker"], env=env, **quiet)  # type: ignore[call-overload]
                       for _ in range(n_workers)]  # fmt: skip
            procs += workers
            url = f"http://127.0.0.1:{port}"
            headers = {"authorization": f"Bearer {token}"}
            deadline = time.monotonic() + 60
            while True:
                try:
                    httpx.get(url + "/api/v1/drives", headers=headers, timeout=1)
                    break
                except httpx.HTTPError:
                    assert time.monotonic() < deadline, "node did not start"
                    time.sleep(0.2)
            drives = [f"j{k:04d}" for k in range(n_drives)]
            with httpx.Client(base_url=url, headers=headers) as c:
                for d in drives:
                    assert c.post("/api/v1/drives", json={"id": d}).status_code == 201
            time.sleep(5.0)  # the workers take their leases and compile
            pids = {"node": [node.pid], "workers": [w.pid for w in workers], "nats": [nats.pid]}
            cpu0 = {k: sum(cpu_seconds(p) for p in v) for k, v in pids.items()}
            pg0 = _postgres_cpu_s()
            applied0 = _applied(pg_url)
            out = subprocess.run(
                [sys.executable, "-m", "benchmarks.loadgen", url, "http", ",".join(drives),
                 str(seconds), str(conns)],
                capture_output=True, text=True, env=os.environ | {"DCMONITOR_TOKEN": token},
            )  # fmt: skip
            if out.returncode != 0:
                raise RuntimeError(f"load generator: {out.stderr.strip()[-800:]}")
            r: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
            applied = _applied(pg_url) - applied0
            cpu = {k: sum(cpu_seconds(p) for p in v) - cpu0[k] for k, v in pids.items()}
            cpu["postgres"] = _postgres_cpu_s() - pg0
            sent = r["samples_per_s"] * r["wall_s"]
            return {
                "acked_per_s": r["samples_per_s"], "p99_ms": r["p99_ms"],
                "node_per_cpu_s": sent / cpu["node"] if cpu["node"] else 0.0,
                "applied_per_s": applied / r["wall_s"],
                "workers_per_cpu_s": applied / cpu["workers"] if cpu["workers"] else 0.0,
                "backlog_samples": max(sent - applied, 0.0),
                "cpu_node": cpu["node"] / r["wall_s"], "cpu_workers": cpu["workers"] / r["wall_s"],
                "cpu_nats": cpu["nats"] / r["wall_s"], "cpu_pg": cpu["postgres"] / r["wall_s"],
            }  # fmt: skip
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=20)
        store_dir.cleanup()
        with psycopg.connect(PG_URL, autocommit=True) as c:
            c.execute(f"DROP SCHEMA {schema} CASCADE")


def main(n_drives: int = 200, seconds: float = 15.0) -> None:
    rows = [(w, one_run(n_drives, w, seconds, 16)) for w in (1, 2)]
    print(f"scale-out on NATS JetStream, {n_drives} drives x 1 s batches, PostgreSQL, one box")
    print(f"  {'workers':8s} {'acked/s':>11s} {'p99 ms':>7s} {'node/CPU-s':>11s} "
          f"{'applied/s':>11s} {'workers/CPU-s':>14s} "
          f"{'CPU node/workers/nats/pg':>25s}")  # fmt: skip
    for w, r in rows:
        print(f"  {w:<8d} {r['acked_per_s']:11,.0f} {r['p99_ms']:7.1f} "
              f"{r['node_per_cpu_s']:11,.0f} {r['applied_per_s']:11,.0f} "
              f"{r['workers_per_cpu_s']:14,.0f} "
              f"{r['cpu_node']:11.2f}/{r['cpu_workers']:.2f}/{r['cpu_nats']:.2f}"
              f"/{r['cpu_pg']:.2f}")  # fmt: skip
    print(
        "  (samples per second; acked = durable in the stream, applied = committed to "
        "PostgreSQL; all on this machine's 2 cores with the load generator)"
    )


if __name__ == "__main__":
    main()
