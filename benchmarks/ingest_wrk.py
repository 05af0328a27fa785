"""Issue 13's yardstick: wrk beside `dcmonitor serve`, the defaults beside one process.

wrk (C, from Debian's packages) sends 1 s JSON batches of 1000 interval means for 1000
drives, one drive per request, over 32 keep-alive connections from 2 threads, as fast as
they are acknowledged (``wrk_ingest.lua``). It needs a tenth of a core for a million
samples a second, where this repository's Python load generator (``loadgen.py``) needs
several times that: the server's figure is not capped by its load. The service with its
defaults (a process per core) and with ``DCMONITOR_WORKERS=1`` take the load in turns,
``ROUNDS`` each, on a fresh SQLite file each time; each run must end with no refusal and
the service's own count of applied batches equal to wrk's.

The drives are new, so each one's first 300 s of running are its cold-start calibration
window, which runs a second filter (``service/cold_start.py``): every batch of these runs
is in it, the dearest case. The defaults also take the load on drives registered warm
(``cold_at_creation`` false), the steady state of a plant's fleet, whose drives are in a
window only after a cold start.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from benchmarks import ingest
from benchmarks.loadgen import T_BASE, payload

SCRIPT = Path(__file__).with_name("wrk_ingest.lua")
ROUNDS, SECONDS, DRIVES, CONNS, THREADS = 3, 15, 1000, 32, 2
#: Warm-up on other drives first, s: the figures are of a running service.
WARM_S = 3
#: (label, DCMONITOR_WORKERS or None for the defaults, drives created cold), in turns.
CONFIGURATIONS = (("defaults", None, True), ("DCMONITOR_WORKERS=1", "1", True),
                  ("defaults, drives out of the window", None, False))  # fmt: skip


def _wrk(server: ingest.Server, tmp: Path, prefix: str, seconds: int) -> subprocess.Popen[str]:
    env = os.environ | {"WRK_VA": str(tmp / "va.json"), "WRK_IA": str(tmp / "ia.json"),
                        "WRK_TOKEN": server.token, "WRK_PREFIX": prefix,
                        "WRK_DRIVES": str(DRIVES), "WRK_T0": repr(T_BASE),
                        "WRK_THREADS": str(THREADS)}  # fmt: skip
    cmd = ["wrk", "-t", str(THREADS), "-c", str(CONNS), "-d", f"{seconds}s", "--timeout", "10s",
           "-s", str(SCRIPT), server.url]  # fmt: skip
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip


def _result(proc: subprocess.Popen[str]) -> dict[str, float]:
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"wrk failed: {err[-500:]}")
    got: dict[str, float] = json.loads(out.strip().splitlines()[-1])
    if got["refused"] or got["errors"]:
        raise RuntimeError(f"wrk: {got['refused']} refused, {got['errors']} errors: {err[-500:]}")
    return got


def _applied(server: ingest.Server) -> int:
    """Batches the service applied, by its own count (every process's, in /metrics)."""
    text = ingest.httpx.get(server.url + "/metrics", headers=server.headers, timeout=30).text
    return round(sum(float(line.rsplit(" ", 1)[1]) for line in text.splitlines()
                     if line.startswith("dcmonitor_batches_ingested_total")))  # fmt: skip


def measure(tmp: Path, workers: str | None, cold: bool = True) -> dict[str, float]:
    """One run: a fresh service (``workers`` None: its defaults), its drives created (in
    their calibration window, or with ``cold`` False registered warm, out of it), a
    warm-up on others, then ``SECONDS`` of load."""
    env = {} if workers is None else {"DCMONITOR_WORKERS": workers}
    db = tmp / f"wrk-{workers}-{time.monotonic_ns()}.db"
    server = ingest.Server(db, **env)
    try:
        with ingest.httpx.Client(base_url=server.url, headers=server.headers) as c:
            for p in ("w", "d"):
                for k in range(DRIVES):
                    r = c.post("/api/v1/drives",
                               json={"id": f"{p}{k:04d}", "cold_at_creation": cold})  # fmt: skip
                    assert r.status_code == 201, r.text
        _result(_wrk(server, tmp, "w", WARM_S))
        before = _applied(server)
        cpu0, t0 = ingest.cpu_seconds(server.proc.pid), time.perf_counter()
        proc = _wrk(server, tmp, "d", SECONDS)
        wrk_cpu = 0.0
        while proc.poll() is None:  # wrk's own CPU time, read while it runs
            try:
                wrk_cpu = ingest.cpu_seconds(proc.pid)
            except (FileNotFoundError, ProcessLookupError):
                break
            time.sleep(0.25)
        got = _result(proc)
        wall = time.perf_counter() - t0
        cpu = ingest.cpu_seconds(server.proc.pid) - cpu0
        applied = _applied(server) - before
        # Every acknowledged batch was applied; at most one more per connection, in flight
        # when wrk stopped.
        if not got["requests"] <= applied <= got["requests"] + CONNS:
            raise RuntimeError(f"wrk saw {got['requests']} acks, the service applied {applied}")
        samples = got["requests"] * 1000
        return {"samples_per_s": samples / got["seconds"], "p99_ms": got["p99_ms"],
                "server_cores": cpu / wall, "per_cpu_s": samples / cpu,
                "wrk_cores": wrk_cpu / wall,
                "processes": float(len(ingest._children(server.proc.pid)) or 1)}  # fmt: skip
    finally:
        server.stop()


def _span(rows: list[dict[str, float]], key: str, scale: float = 1.0, fmt: str = ".2f") -> str:
    """The lowest and highest of ``key`` over the rounds, divided by ``scale``."""
    lo, hi = min(r[key] for r in rows) / scale, max(r[key] for r in rows) / scale
    return f"{lo:{fmt}}-{hi:{fmt}}"


def main() -> None:
    if shutil.which("wrk") is None:
        print("wrk is not installed (make bench installs it: apt-get install wrk)")
        return
    rows: list[tuple[str, dict[str, float]]] = []
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        va, ia = payload()
        (tmp / "va.json").write_bytes(va)
        (tmp / "ia.json").write_bytes(ia)
        for k in range(ROUNDS):
            for label, workers, cold in CONFIGURATIONS:
                rows.append((label, measure(tmp, workers, cold)))
                r = rows[-1][1]
                print(f"  round {k + 1}, {label:20s} {r['samples_per_s']:12,.0f} samples/s  "
                      f"p99 {r['p99_ms']:6.1f} ms", flush=True)  # fmt: skip
    print(f"wrk: {DRIVES} drives x 1 s JSON batches, {CONNS} connections, {THREADS} threads, "
          f"{SECONDS} s, {ROUNDS} rounds in turns")  # fmt: skip
    print(f"  {'service':34s} {'samples/s':>19s} {'p99 ack ms':>13s} {'server cores':>13s}"
          f" {'per server CPU-s':>19s} {'wrk cores':>10s}")  # fmt: skip
    for label, _, cold in CONFIGURATIONS:
        rs = [r for lab, r in rows if lab == label]
        n = int(rs[0]["processes"])
        name = f"{label} ({n} process{'es' if n > 1 else ''})" if cold else label

        print(
            f"  {name:34s} {_span(rs, 'samples_per_s', 1e6) + ' M':>19s}"
            f" {_span(rs, 'p99_ms', 1, '.0f'):>13s} {_span(rs, 'server_cores'):>13s}"
            f" {_span(rs, 'per_cpu_s', 1e6) + ' M':>19s} {_span(rs, 'wrk_cores'):>10s}"
        )
    print(
        "  (goal: 2,000,000 samples/s with p99 <= 50 ms with the defaults, wrk beside it;"
        " the first two rows on new drives, each batch in its cold calibration window)"
    )


if __name__ == "__main__":
    main()
