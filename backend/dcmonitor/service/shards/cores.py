"""How many cores this process may use: what ``DCMONITOR_WORKERS=0`` (the default) counts.

``os.cpu_count()`` is the machine's count, and a container sees the host's: 64 processes
on a host of 64 cores for a container limited to 2 would each be throttled by the CFS
quota in turn, and an ack would wait for the throttled process. So the count is the CPUs
this process may run on (its affinity, which a cpuset limits), and no more than its CPU
quota allows (``docker run --cpus``, a Kubernetes CPU limit: cgroup v2 ``cpu.max``, v1
``cpu.cfs_quota_us``), rounded down, at least 1.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

CGROUP_ROOT = Path("/sys/fs/cgroup")


def usable_cores(cgroup_root: Path = CGROUP_ROOT, proc_cgroup: Path = Path("/proc/self/cgroup")
                 ) -> int:  # fmt: skip
    """The cores this process may use (affinity, then the CPU quota of its cgroups)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        n = os.cpu_count() or 1
    quota = cpu_quota_cores(cgroup_root, proc_cgroup)
    if quota is not None:
        n = min(n, max(1, math.floor(quota)))
    return max(1, n)


def cpu_quota_cores(cgroup_root: Path = CGROUP_ROOT,
                    proc_cgroup: Path = Path("/proc/self/cgroup")) -> float | None:  # fmt: skip
    """The tightest CPU quota on this process's cgroup and its ancestors, in cores (None:
    none set, or no cgroup file to read)."""
    try:
        lines = proc_cgroup.read_text().splitlines()
    except OSError:
        return None
    found: list[float] = []
    for line in lines:
        _, controllers, path = (line.split(":", 2) + ["", ""])[:3]
        if controllers == "":  # cgroup v2: "0::/path"
            found += _along(cgroup_root, path, _v2_quota)
        elif "cpu" in controllers.split(","):  # cgroup v1: "4:cpu,cpuacct:/path"
            mount = cgroup_root / controllers
            if not mount.exists():
                mount = cgroup_root / "cpu"
            found += _along(mount, path, _v1_quota)
    return min(found) if found else None


def _along(mount: Path, path: str, read: Callable[[Path], float | None]) -> list[float]:
    """The quotas from the cgroup at ``path`` under ``mount`` up to the mount itself (a
    container usually sees its own cgroup as the root)."""
    out = []
    parts = [p for p in path.strip("/").split("/") if p]
    for k in range(len(parts), -1, -1):
        q = read(mount.joinpath(*parts[:k]))
        if q is not None:
            out.append(q)
    return out


def _v2_quota(d: Path) -> float | None:
    try:
        quota, period = (d / "cpu.max").read_text().split()[:2]
    except (OSError, ValueError):
        return None
    if quota == "max" or float(period) <= 0:
        return None
    return float(quota) / float(period)


def _v1_quota(d: Path) -> float | None:
    try:
        quota = int((d / "cpu.cfs_quota_us").read_text())
        period = int((d / "cpu.cfs_period_us").read_text())
    except (OSError, ValueError):
        return None
    if quota <= 0 or period <= 0:  # -1: no quota
        return None
    return quota / period
