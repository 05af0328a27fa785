"""End-to-end `dcmonitor replay` throughput on a 3-hour 1 kHz file (10.8 M rows).

The file is simulated once and kept under out/bench/ (git-ignored). The replay
runs as a fresh process, as a user would run it: start-up, numba cache load,
parse, filter and output all count.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "out" / "bench" / "heating-3h"


def ensure_samples(minutes: float = 180.0) -> Path:
    samples = DATA / "samples.csv"
    if not samples.exists():
        print(f"simulating {minutes:.0f} min at 1 kHz into {DATA} (once) ...", flush=True)
        subprocess.run(
            [sys.executable, "-m", "dcmonitor.cli", "simulate", "ripple-heating",
             "--duration", str(minutes), "--out", str(DATA)],
            check=True,
        )  # fmt: skip
    return samples


def main() -> tuple[int, float]:
    samples = ensure_samples()
    with open(samples, "rb") as f:
        rows = sum(1 for _ in f) - 1
    out = DATA / "estimates.csv"
    cmd = [sys.executable, "-m", "dcmonitor.cli", "replay", str(samples), "--out", str(out)]
    subprocess.run([*cmd, "--no-progress"], check=True)  # warm the numba cache and page cache
    t0 = time.perf_counter()
    subprocess.run([*cmd, "--no-progress"], check=True)
    wall = time.perf_counter() - t0
    mb = samples.stat().st_size / 1e6
    print(f"{'replay, end to end (fresh process)':55s} {rows / wall:14,.0f} rows/s")
    print(f"  {rows:,} rows, {mb:.0f} MB, {wall:.2f} s wall (goal: < 15 s)")
    return rows, wall


if __name__ == "__main__":
    main()
