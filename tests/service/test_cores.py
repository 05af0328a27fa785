"""The cores `dcmonitor serve` counts by default (:mod:`dcmonitor.service.shards.cores`):
affinity, then the CPU quota of the process's cgroups, read from real files laid out as
cgroup v1 and v2 mount them."""

from __future__ import annotations

import os
from pathlib import Path

from dcmonitor.service.settings import Settings
from dcmonitor.service.shards.cores import cpu_quota_cores, usable_cores
from dcmonitor.service.shards.supervisor import worker_count


def _write(root: Path, rel: str, text: str) -> None:
    (root / rel).parent.mkdir(parents=True, exist_ok=True)
    (root / rel).write_text(text)


def test_v2_quota_is_the_tightest_along_the_path(tmp_path: Path) -> None:
    _write(tmp_path, "proc", "0::/kubepods/pod1/ctr\n")
    _write(tmp_path, "cg/cpu.max", "max 100000\n")
    _write(tmp_path, "cg/kubepods/cpu.max", "800000 100000\n")
    _write(tmp_path, "cg/kubepods/pod1/ctr/cpu.max", "250000 100000\n")
    assert cpu_quota_cores(tmp_path / "cg", tmp_path / "proc") == 2.5
    cores = len(os.sched_getaffinity(0))
    assert usable_cores(tmp_path / "cg", tmp_path / "proc") == min(cores, 2)  # rounded down


def test_v1_quota_and_no_quota(tmp_path: Path) -> None:
    _write(tmp_path, "proc", "4:memory:/x\n3:cpu,cpuacct:/docker/abc\n0::/\n")
    _write(tmp_path, "cg/cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "150000\n")
    _write(tmp_path, "cg/cpu,cpuacct/docker/abc/cpu.cfs_period_us", "100000\n")
    assert cpu_quota_cores(tmp_path / "cg", tmp_path / "proc") == 1.5
    assert usable_cores(tmp_path / "cg", tmp_path / "proc") == 1
    _write(tmp_path, "cg/cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "-1\n")  # no quota
    assert cpu_quota_cores(tmp_path / "cg", tmp_path / "proc") is None
    assert usable_cores(tmp_path / "cg", tmp_path / "proc") == len(os.sched_getaffinity(0))


def test_a_quota_below_one_core_still_runs_one_process(tmp_path: Path) -> None:
    _write(tmp_path, "proc", "0::/\n")
    _write(tmp_path, "cg/cpu.max", "20000 100000\n")
    assert cpu_quota_cores(tmp_path / "cg", tmp_path / "proc") == 0.2
    assert usable_cores(tmp_path / "cg", tmp_path / "proc") == 1


def test_no_cgroup_files_is_the_affinity(tmp_path: Path) -> None:
    assert cpu_quota_cores(tmp_path / "none", tmp_path / "missing") is None
    assert usable_cores(tmp_path / "none", tmp_path / "missing") == len(os.sched_getaffinity(0))


def test_the_default_is_a_process_per_usable_core_and_scale_out_one() -> None:
    assert Settings().workers == 0
    assert worker_count(Settings()) == usable_cores()
    assert worker_count(Settings(workers=1)) == 1
    assert worker_count(Settings(workers=0, nats_url="nats://127.0.0.1:4222")) == 1
