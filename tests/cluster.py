"""Real processes for the scale-out tests: a nats-server of the test's own (its own port
and file store), the shared PostgreSQL (a schema of the test's own), ingest and API nodes
(`dcmonitor serve`) and workers (`dcmonitor worker`)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from dcmonitor.service.store import Store, open_store
from serving import ServeProcess, free_port

NATS_SERVER = shutil.which("nats-server") or "/usr/sbin/nats-server"


class NatsServer:
    """nats-server with JetStream on file storage in ``store_dir``; restartable on the
    same port and files."""

    def __init__(self, store_dir: Path) -> None:
        self.port = free_port()
        self.url = f"nats://127.0.0.1:{self.port}"
        self.store_dir = store_dir
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> NatsServer:
        args = [NATS_SERVER, "-a", "127.0.0.1", "-p", str(self.port), "-js", "-sd",
                str(self.store_dir)]  # fmt: skip
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 20
        while True:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.5).close()
                time.sleep(0.3)  # JetStream ready just after the port
                return self
            except OSError:
                assert self.proc.poll() is None, "nats-server exited"
                assert time.monotonic() < deadline, "nats-server did not start"
                time.sleep(0.1)

    def kill(self) -> None:
        if self.proc is not None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)
            self.proc = None

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)
        self.proc = None


class WorkerProcess:
    def __init__(self, env: dict[str, str], log: Path) -> None:
        self.env, self.log_path = env, log
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> WorkerProcess:
        exe = Path(sys.executable).parent / "dcmonitor"
        self._log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen([str(exe), "worker"], env=self.env, stdout=self._log,
                                     stderr=subprocess.STDOUT)  # fmt: skip
        return self

    def kill(self) -> None:
        """SIGKILL: no hand-back; its leases must expire and the others take over."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self.proc = None
        self._log.close()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=20)
        self.proc = None
        self._log.close()


class Cluster:
    """One nats-server, one PostgreSQL schema, and the nodes and workers a test starts."""

    def __init__(self, tmp: Path, pg_url: str, partitions: int = 8) -> None:
        self.tmp = tmp
        self.nats = NatsServer(tmp / "jetstream").start()
        self.pg_url = pg_url
        self.env = os.environ | {
            "DCMONITOR_DATABASE_URL": pg_url, "DCMONITOR_NATS_URL": self.nats.url,
            "DCMONITOR_PARTITIONS": str(partitions), "DCMONITOR_LEASE_S": "2",
        }  # fmt: skip
        self.nodes: list[ServeProcess] = []
        self.workers: list[WorkerProcess] = []
        self.store: Store = open_store(pg_url)

    def node(self) -> ServeProcess:
        env = {k: v for k, v in self.env.items() if k.startswith("DCMONITOR_")}
        n = ServeProcess(self.tmp / f"node{len(self.nodes)}.db", **env).start()
        self.nodes.append(n)
        return n

    def worker(self) -> WorkerProcess:
        w = WorkerProcess(self.env, self.tmp / f"worker{len(self.workers)}.log").start()
        self.workers.append(w)
        return w

    def owned_partitions(self) -> dict[int, str]:
        """Partition -> owner, as the workers have recorded them in the store."""
        import psycopg

        with psycopg.connect(self.pg_url, autocommit=True) as c:
            rows = c.execute("SELECT p, owner FROM partitions").fetchall()
        return {int(p): str(owner) for p, owner in rows}

    def wait_for(self, what: str, cond: Any, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                logs = "\n".join(w.log_path.read_text(errors="replace")[-3000:]
                                 for w in self.workers)  # fmt: skip
                raise AssertionError(f"timed out waiting for {what}\n{logs}")
            time.sleep(0.2)

    def close(self) -> None:
        for w in self.workers:
            if w.proc is not None:
                w.stop()
        for n in self.nodes:
            n.close()
        self.nats.stop()
        self.store.close()
