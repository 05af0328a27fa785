"""What the fleet page's forecast column costs the server: `GET /api/v1/forecasts` over
1000 drives, each with 10 min of 1 s history rows of an erratic duty.

The rows are written through the store before the service starts; one live batch per
drive then gives each an estimate at now. The first request computes every drive's
forecast (as every 30 s while a fleet page is open, when the cache runs out); the second
is served from the cache. Server CPU time is read from /proc.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import httpx2 as httpx
import numpy as np

from benchmarks.ingest import Server, cpu_seconds
from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.store import HistoryRow, SqliteStore
from dcmonitor.simulation.ripple_plant import synthetic_run

WINDOW_S = 600


def _duty_rows(rng: np.random.Generator, t: np.ndarray) -> list[HistoryRow]:
    """1 s rows of a duty that changes every 20-90 s between 3 and 12 A, 30 and 90 rad/s."""
    rows, k = [], 0
    while k < t.size:
        n = int(rng.integers(20, 91))
        i, w = float(rng.uniform(3.0, 12.0)), float(rng.uniform(30.0, 90.0))
        rows += [HistoryRow(float(x), 60.0, 40.0, w, i, True, 1.0, 0.0) for x in t[k : k + n]]
        k += n
    return rows


def _prepare(db: Path, n_drives: int) -> list[str]:
    drives = [f"f{k:04d}" for k in range(n_drives)]
    server = Server(db, DCMONITOR_WORKERS="1")
    try:
        with httpx.Client(base_url=server.url, headers=server.headers) as c:
            for d in drives:
                assert c.post("/api/v1/drives", json={"id": d}).status_code == 201
    finally:
        server.stop()
    store = SqliteStore(db)
    rng = np.random.default_rng(7)
    t = time.time() - WINDOW_S - 5.0 + np.arange(WINDOW_S, dtype=np.float64)
    snap = DriveEstimator().snapshot()
    for d in drives:
        store.commit_batch(d, 0, _duty_rows(rng, t), snap)
    store.close()
    return drives


def _measure(db: Path, drives: list[str], workers: str) -> tuple[float, float, float]:
    server = Server(db, DCMONITOR_WORKERS=workers)
    run = synthetic_run(MotorParameters(), 1.0, noise_seed=3)
    try:
        with httpx.Client(base_url=server.url, headers=server.headers, timeout=120) as c:
            t0 = time.time() - 2.0
            for d in drives:
                r = c.post(f"/api/v1/drives/{d}/samples", json=run.batch(0, t0_s=t0) | {"seq": 1})
                assert r.status_code == 200, r.text
            cpu0, wall0 = cpu_seconds(server.proc.pid), time.perf_counter()
            r = c.get("/api/v1/forecasts", params={"window_s": WINDOW_S})
            wall, cpu = time.perf_counter() - wall0, cpu_seconds(server.proc.pid) - cpu0
            got = {f["drive_id"] for f in r.json()}
            assert r.status_code == 200 and len(got) == len(drives), sorted(set(drives) - got)[:20]
            wall1 = time.perf_counter()
            assert len(c.get("/api/v1/forecasts", params={"window_s": WINDOW_S}).json()) == len(
                drives
            )
            cached = time.perf_counter() - wall1
        return wall, cpu, cached
    finally:
        server.stop()


def main(n_drives: int = 1000) -> None:
    head = f"fleet forecasts, {n_drives} drives x 10 min of 1 s rows"
    print(f"{head:55s} {'wall s':>8s} {'server CPU-s':>13s} {'ms/drive':>9s}"
          f" {'cached ms':>10s}")  # fmt: skip
    for workers, where in (("1", "1 process"), ("0", "a process per core")):
        with tempfile.TemporaryDirectory() as tmp_s:
            db = Path(tmp_s) / "forecast.db"
            wall, cpu, cached = _measure(db, _prepare(db, n_drives), workers)
        label = f"first request (every 30 s with a fleet page open), {where}"
        print(f"  {label:53s} {wall:8.2f} {cpu:13.2f} {1000 * cpu / n_drives:9.2f}"
              f" {1000 * cached:10.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
