"""``dcmonitor serve`` on several cores: one listening socket, one process per core.

The supervisor prepares the store (its schema brought up to date once, before anyone
writes), binds the port and starts ``workers`` processes that inherit the socket (the
kernel hands each connection to one of them) and a directory for their Unix sockets. It
stops them all on SIGTERM or SIGINT, and all of them, with a non-zero exit, when one
dies: a service manager restarts the whole service, which resumes every drive from the
store as after any stop. Killed itself, it takes its processes with it (they ask the
kernel for SIGKILL when their parent dies), so nothing is left serving on the port.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dcmonitor.service.settings import Settings
from dcmonitor.service.shards.cores import usable_cores

log = logging.getLogger("dcmonitor.shards")

_ENV = "DCMONITOR_SHARD_PLACE"  # "index/count/fd/parent pid/run_dir", for the processes only
_PR_SET_PDEATHSIG = 1
#: How long the supervisor waits for its port to be free, s.
BIND_WAIT_S = 10.0


@dataclass(frozen=True)
class Place:
    """Which of ``count`` processes this is, and where their Unix sockets are."""

    index: int
    count: int
    run_dir: Path


def worker_count(settings: Settings) -> int:
    """How many processes ``dcmonitor serve`` runs (``workers``; 0: one per core). One in
    scale-out, whose ingest and API nodes scale as separate processes already."""
    if settings.nats_url:
        return 1
    return settings.workers or usable_cores()


def serve(settings: Settings, count: int) -> int:
    """Run ``count`` processes of the service until a signal or one of them ends; the exit
    code (0 after a signal)."""
    from dcmonitor.service.store import open_store

    open_store(settings.database_url).close()  # the schema, once, before they start
    sock = _bind(settings.host, settings.port)
    sock.set_inheritable(True)
    run_dir = Path(tempfile.mkdtemp(prefix="dcmonitor-shards-"))
    port = sock.getsockname()[1]
    log.info("dcmonitor: %d processes on %s:%d", count, settings.host, port)
    procs: list[subprocess.Popen[bytes]] = []
    stopping = False

    def stop(signum: int, _: Any) -> None:
        nonlocal stopping
        stopping = True
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)

    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        for k in range(count):
            env = os.environ | {_ENV: f"{k}/{count}/{sock.fileno()}/{os.getpid()}/{run_dir}"}
            procs.append(subprocess.Popen(
                [sys.executable, "-c", "from dcmonitor.service.shards.supervisor import "
                 "run_process; run_process()"], env=env, pass_fds=(sock.fileno(),)))  # fmt: skip
        sock.close()  # the processes hold it
        code = 0
        while True:
            ended = [p for p in procs if p.poll() is not None]
            if ended:
                if not stopping:
                    code = ended[0].returncode or 1
                    log.error("dcmonitor: process %d ended (%s); stopping the service",
                              procs.index(ended[0]), ended[0].returncode)  # fmt: skip
                    stop(signal.SIGTERM, None)
                break
            time.sleep(0.2)
        deadline = time.monotonic() + 30.0
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return code
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for p in procs:
            if p.poll() is None:
                p.kill()
        shutil.rmtree(run_dir, ignore_errors=True)


def _bind(host: str, port: int) -> socket.socket:
    """The listening socket. A port still held by the processes of a service just killed
    (their last threads exiting) is waited for, up to ``BIND_WAIT_S``."""
    deadline = time.monotonic() + BIND_WAIT_S
    while True:
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
            sock.listen(2048)
            return sock
        except OSError as e:
            sock.close()
            if e.errno != errno.EADDRINUSE or time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def run_process() -> None:
    """One of the processes :func:`serve` starts (its place in ``DCMONITOR_SHARD_PLACE``)."""
    import uvicorn

    from dcmonitor.cli import uvicorn_options
    from dcmonitor.service.app import create_app

    with contextlib.suppress(OSError, AttributeError):  # Linux: die with the supervisor
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    index, count, fd, parent, run_dir = os.environ.pop(_ENV).split("/", 4)
    if os.getppid() != int(parent):  # the supervisor is gone already
        sys.exit(1)
    place = Place(int(index), int(count), Path(run_dir))
    settings = Settings()
    sock = socket.socket(fileno=int(fd))
    options = uvicorn_options(settings)
    options.pop("host"), options.pop("port")
    app = create_app(settings, place, settle_heap=True)
    config = uvicorn.Config(app, log_level="info", **options)
    uvicorn.Server(config).run(sockets=[sock])
