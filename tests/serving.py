"""The service under test: `dcmonitor serve` as a real process (started, stopped, restarted
on the same port and file), or the app in a TestClient; tokens for either."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx2 as httpx
from fastapi.testclient import TestClient

from dcmonitor.service.app import create_app
from dcmonitor.service.auth import new_token
from dcmonitor.service.settings import Settings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServeProcess:
    def __init__(self, db: Path, port: int | None = None, **env: str) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        # One process unless a test asks for more (or, with DCMONITOR_WORKERS="", for the
        # default: a process per core): each test means one service's behaviour.
        self.env = os.environ | {"DCMONITOR_PORT": str(self.port), "DCMONITOR_WORKERS": "1",
                                 "DCMONITOR_DATABASE_URL": f"sqlite:///{db}"} | env  # fmt: skip
        if self.env["DCMONITOR_WORKERS"] == "":
            del self.env["DCMONITOR_WORKERS"]
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = db.with_suffix(".log")
        self.log: Any = None
        self.admin_token = self.token("admin")
        self.headers = {"authorization": f"Bearer {self.admin_token}"}
        self.http = httpx.Client(base_url=self.url, headers=self.headers, timeout=30)

    @property
    def ws_url(self) -> str:
        return self.url.replace("http://", "ws://", 1)

    def token(self, role: str, *drives: str) -> str:
        """A new token, made by `dcmonitor token create` against the server's database."""
        args = [str(Path(sys.executable).parent / "dcmonitor"), "token", "create", "--role", role]
        for d in drives:
            args += ["--drive", d]
        out = subprocess.run(args, env=self.env, check=True, capture_output=True, text=True)
        return out.stdout.strip().splitlines()[-1]

    def start(self, timeout_s: float = 30.0) -> ServeProcess:
        exe = Path(sys.executable).parent / "dcmonitor"
        self.log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen([str(exe), "serve"], env=self.env, stdout=self.log,
                                     stderr=subprocess.STDOUT)  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                httpx.get(f"{self.url}/api/v1/drives", timeout=1)
                return self
            except httpx.TransportError:
                exited = self.proc.poll() is not None
                if exited or time.monotonic() > deadline:
                    self.kill()  # nothing left running or open behind the failed start
                    why = "server exited" if exited else f"server did not start in {timeout_s} s"
                    raise AssertionError(f"{why}: {self.log_text()[-2000:]}") from None
                time.sleep(0.2)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=15)
        self.proc = None
        if self.log is not None:
            self.log.close()
            self.log = None

    def log_text(self) -> str:
        """What the server has written to stdout and stderr so far."""
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def kill(self) -> None:
        """SIGKILL: no shutdown, no flush; what was acknowledged must survive it."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(timeout=15)
        self.proc = None
        self.stop()

    def close(self) -> None:
        """Stop for good: the server and the client's connections."""
        self.stop()
        self.http.close()


def make_token(client: TestClient, role: str, *drives: str) -> str:
    """A new token of ``role`` in the app's store."""
    token, rec = new_token(role, drives)
    client.app.state.store.create_token(rec)  # type: ignore[attr-defined]
    return token


def authorized(client: TestClient, role: str = "admin", *drives: str) -> TestClient:
    """``client`` with a new token of ``role`` on every request."""
    client.headers["authorization"] = f"Bearer {make_token(client, role, *drives)}"
    return client


def api_client(db_url: str, **settings: object) -> TestClient:
    """A TestClient of a fresh app on ``db_url`` (enter it with ``with``)."""
    return TestClient(create_app(Settings(database_url=db_url, **settings)))  # type: ignore[arg-type]


#: The local PostgreSQL server (trust auth); tests use a schema of their own in it.
PG_URL = os.environ.get("DCMONITOR_TEST_PG_URL", "postgresql://postgres@127.0.0.1:5432/test")


@contextmanager
def pg_schema() -> Iterator[str]:
    """A fresh schema in the test database, dropped afterwards; yields a URL that uses it."""
    import psycopg

    name = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(PG_URL, autocommit=True) as c:
        c.execute(f"CREATE SCHEMA {name}")
    try:
        yield f"{PG_URL}?options=-csearch_path%3D{name}"
    finally:
        with psycopg.connect(PG_URL, autocommit=True) as c:
            c.execute(f"DROP SCHEMA {name} CASCADE")


@contextmanager
def held_writers_turn(db: Path) -> Iterator[Any]:
    """Another process holding the writers' turn of the SQLite file ``db`` (as the other
    process of a sharded service does while it commits); yields ``release()``."""
    from dcmonitor.service.store.sqlite import writers_lock_path

    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDWR); "
         "fcntl.flock(fd, fcntl.LOCK_EX); print('held', flush=True); sys.stdin.readline()",
         writers_lock_path(db)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip

    def release() -> None:
        assert holder.stdin is not None
        holder.stdin.write("\n")
        holder.stdin.flush()

    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        yield release
    finally:
        holder.kill()
        holder.communicate(timeout=30)  # reaped, its pipes closed
