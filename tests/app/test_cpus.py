"""The CPUs a process may use (``swarm_common.cpus``): its affinity, capped by a cgroup v2
quota, which ``--agents-per-process auto``, the sweep and the bench's CPU ceiling count."""

from __future__ import annotations

import os

import pytest

from swarm_common import cpus
from swarm_ctl import config
from swarm_ctl.launch import per_process


def _cgroup(tmp_path, rel: str, quotas: dict[str, str]):
    """A fake /sys/fs/cgroup under tmp_path with cpu.max files, and a /proc/self/cgroup."""
    root = tmp_path / "cg"
    for d, text in quotas.items():
        (root / d).mkdir(parents=True, exist_ok=True)
        (root / d / "cpu.max").write_text(text)
    (root / rel.lstrip("/")).mkdir(parents=True, exist_ok=True)
    proc = tmp_path / "proc_cgroup"
    proc.write_text(f"0::{rel}\n")
    return root, proc


def test_the_tightest_quota_of_the_cgroup_and_its_ancestors_counts(tmp_path):
    root, proc = _cgroup(tmp_path, "/a/b", {".": "max 100000", "a": "150000 100000",
                                           "a/b": "300000 100000"})  # fmt: skip
    assert cpus.cgroup_quota(root, proc) == 1.5
    root, proc = _cgroup(tmp_path / "2", "/x", {".": "max 100000", "x": "max 100000"})
    assert cpus.cgroup_quota(root, proc) is None
    assert cpus.cgroup_quota(tmp_path / "none", tmp_path / "missing") is None


def test_auto_spreads_the_agents_over_the_cpus_the_launcher_may_use(monkeypatch):
    """One process per usable CPU but one (the SITL's and router's): on two CPUs one process
    for all four agents, on three two of two, on eight four of one."""
    sc = config.load("paper")  # 4 agents
    monkeypatch.setattr(cpus, "cgroup_quota", lambda: None)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})  # e.g. taskset -c 0,1
    monkeypatch.setattr(os, "cpu_count", lambda: 64)  # the host's count is not the limit
    assert cpus.usable_cpus() == 2 and per_process("auto", sc) == 4
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3})
    assert per_process("auto", sc) == 4  # one CPU: one process for all four
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2})
    assert per_process("auto", sc) == 2
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)))
    assert per_process("auto", sc) == 1
    monkeypatch.setattr(cpus, "cgroup_quota", lambda: 2.5)  # docker run --cpus 2.5
    assert cpus.usable_cpus() == 3 and per_process("auto", sc) == 2
    monkeypatch.setattr(cpus, "cgroup_quota", lambda: 0.25)
    assert cpus.usable_cpus() == 1


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="Linux affinity")
def test_this_process_counts_its_own_affinity():
    assert 1 <= cpus.usable_cpus() <= len(os.sched_getaffinity(0))
