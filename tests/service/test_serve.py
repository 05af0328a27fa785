"""`dcmonitor serve` as a real process: configuration from the environment, HTTP on a port."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx2 as httpx


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_serve_reads_the_environment_and_answers(tmp_path: Path) -> None:
    port = _free_port()
    env = os.environ | {"DCMONITOR_PORT": str(port),
                        "DCMONITOR_DATABASE_URL": f"sqlite:///{tmp_path / 'x.db'}"}  # fmt: skip
    exe = Path(sys.executable).parent / "dcmonitor"
    proc = subprocess.Popen([str(exe), "serve"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/api/v1/drives", timeout=1)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "server did not start"
                time.sleep(0.2)
        assert r.status_code == 200 and r.json() == []
        assert httpx.get(f"http://127.0.0.1:{port}/openapi.json").json()["info"]["title"] == (
            "dcmonitor"
        )
        assert (tmp_path / "x.db").exists()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        assert proc.stdout is not None
        proc.stdout.close()
