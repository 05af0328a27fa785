"""Ingest per server CPU-second, this tree beside the code issue 13 started from, one run.

This machine's speed drifts from day to day (the same history query took 35 ms one
day and 94 ms another), so a figure measured on another day says little about a
change. Here the service at ``BASELINE`` (checked out from this repository's history
into a temporary worktree) and the service of this tree take the same load in turns,
three times each: 1000 drives, 1 s JSON batches of 1000 samples, one drive per
request, 16 connections, on SQLite. The load generator is this tree's in both.

The drives are registered warm (``cold_at_creation`` false), as a plant's running fleet
is: out of a cold-start calibration window. In one, the two trees do different work in a
run of seconds: this tree runs the window's second filter batch by batch (so that a
checkpoint can carry it), where the baseline only kept the samples and filtered all
300 s of them in one call at the window's end, after the run (``service/cold_start.py``).
``benchmarks/ingest_wrk.py`` measures this tree in the window too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks import ingest

#: The last commit before issue 13's work on the ingest path (its figure: 0.41-0.51 M
#: samples per server CPU-s, measured that day).
BASELINE = "d83a2ee"
ROOT = Path(__file__).resolve().parent.parent
ROUNDS, SECONDS, DRIVES = 3, 15.0, 1000


def _load(server: ingest.Server, drives: list[str], seconds: float) -> dict[str, float]:
    """This tree's load generator, whichever tree the server runs."""
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.loadgen", server.url, "http", ",".join(drives),
         str(seconds), "16"],
        check=True, capture_output=True, text=True, cwd=ROOT,
        env=os.environ | {"DCMONITOR_TOKEN": server.token,
                          "PYTHONPATH": f"{ROOT / 'backend'}{os.pathsep}{ROOT}"},
    )  # fmt: skip
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _measure(tree: Path, db: Path, seconds: float = SECONDS) -> dict[str, float]:
    # PYTHONPATH: the server's code, and its CLI's (the token it makes).
    server = ingest.Server(db, DCMONITOR_WORKERS="1", PYTHONPATH=str(tree / "backend"))
    try:
        drives = [f"m{k:04d}" for k in range(DRIVES)]
        with ingest.httpx.Client(base_url=server.url, headers=server.headers) as c:
            for d in drives:
                r = c.post("/api/v1/drives", json={"id": d, "cold_at_creation": False})
                assert r.status_code == 201, r.text
        cpu0 = ingest.cpu_seconds(server.proc.pid)
        r = _load(server, drives, seconds)
        cpu = ingest.cpu_seconds(server.proc.pid) - cpu0
        r["samples_per_cpu_s"] = r["samples_per_s"] * r["wall_s"] / cpu
        return r
    finally:
        server.stop()


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        base = tmp / "baseline"
        try:
            add = ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), BASELINE]
            made = subprocess.run(add, capture_output=True, text=True)
        except FileNotFoundError:
            print(f"  baseline {BASELINE} not measured: no git command here")
            return
        if made.returncode != 0:
            print(
                f"  baseline {BASELINE} not measured: no git history here "
                f"({made.stderr.strip()[:200]})"
            )
            return
        try:
            # Numba compiles the fresh worktree's kernels on its first batches: not measured.
            _measure(base, tmp / "warm.db", seconds=3.0)
            runs: dict[str, list[dict[str, float]]] = {"baseline": [], "this tree": []}
            for k in range(ROUNDS):
                for name, tree in (("baseline", base), ("this tree", ROOT)):
                    runs[name].append(_measure(tree, tmp / f"{name[0]}{k}.db"))
        finally:
            gone = subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                                   str(base)], capture_output=True, text=True)  # fmt: skip
            if gone.returncode != 0:  # the directory goes with tmp: forget its record
                subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], capture_output=True)
    print(
        f"{'ingest, JSON, 1000 drives, in turns (' + str(ROUNDS) + ' each)':55s} "
        f"{'samples/s':>14s} {'p99 ack ms':>11s} {'per server CPU-s':>17s}"
    )
    for name, rs in runs.items():
        label = f"{name}" + (f" ({BASELINE}, before issue 13)" if name == "baseline" else "")
        for r in rs:
            print(f"  {label:53s} {r['samples_per_s']:14,.0f} {r['p99_ms']:11.1f}"
                  f" {r['samples_per_cpu_s']:17,.0f}")  # fmt: skip
    ratios = sorted(a["samples_per_cpu_s"] / b["samples_per_cpu_s"]
                    for a, b in zip(runs["this tree"], runs["baseline"], strict=True))  # fmt: skip
    print(
        f"  per server CPU-s, this tree / baseline, run by run: "
        f"{ratios[0]:.1f}x to {ratios[-1]:.1f}x (goal: 4x)"
    )


if __name__ == "__main__":
    main()
