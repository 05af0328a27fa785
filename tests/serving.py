"""`dcmonitor serve` as a real process: started, stopped, restarted on the same port and file."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx2 as httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServeProcess:
    def __init__(self, db: Path, port: int | None = None, **env: str) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = os.environ | {"DCMONITOR_PORT": str(self.port),
                                 "DCMONITOR_DATABASE_URL": f"sqlite:///{db}"} | env  # fmt: skip
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout_s: float = 30.0) -> ServeProcess:
        exe = Path(sys.executable).parent / "dcmonitor"
        quiet = subprocess.DEVNULL
        self.proc = subprocess.Popen([str(exe), "serve"], env=self.env, stdout=quiet, stderr=quiet)
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                httpx.get(f"{self.url}/api/v1/drives", timeout=1)
                return self
            except httpx.TransportError:
                assert self.proc.poll() is None, "server exited"
                assert time.monotonic() < deadline, "server did not start"
                time.sleep(0.2)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=15)
        self.proc = None
