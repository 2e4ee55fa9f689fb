"""How many CPUs this process may use: the ones it is allowed to run on (its affinity mask, as
``taskset`` or a container's cpuset sets it) and at most its cgroup v2 CPU quota (``cpu.max``,
as ``docker run --cpus 2`` sets it), not ``os.cpu_count()``, which counts the host's cores.

``launch --agents-per-process auto`` spreads the agents over this many processes, the sweep
starts this many workers, and the swarm bench's CPU ceiling counts this many cores."""

from __future__ import annotations

import math
import os
from pathlib import Path

__all__ = ["cgroup_quota", "usable_cpus"]


def cgroup_quota(cgroup_root: str | Path = "/sys/fs/cgroup", proc_cgroup: str | Path =
                 "/proc/self/cgroup") -> float | None:  # fmt: skip
    """The tightest cgroup v2 CPU quota (CPUs, e.g. 1.5) on this process's cgroup and its
    ancestors, None if there is none (no cgroup v2, or ``max`` all the way up)."""
    try:
        lines = Path(proc_cgroup).read_text().splitlines()
    except OSError:
        return None
    rel = next((ln[3:] for ln in lines if ln.startswith("0::")), None)  # the v2 hierarchy
    if rel is None:
        return None
    root = Path(cgroup_root)
    d = root / rel.lstrip("/")
    best = None
    while True:
        try:
            quota, period = (Path(d) / "cpu.max").read_text().split()[:2]
            if quota != "max" and int(period) > 0:
                cpus = int(quota) / int(period)
                best = cpus if best is None else min(best, cpus)
        except (OSError, ValueError):
            pass
        if d == root or root not in d.parents:
            return best
        d = d.parent


def usable_cpus() -> int:
    """CPUs this process may use (at least 1): its affinity, capped by its CPU quota rounded
    up (1.5 CPUs of quota keep two cores partly busy)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        n = os.cpu_count() or 1
    quota = cgroup_quota()
    if quota is not None:
        n = min(n, max(1, math.ceil(quota)))
    return max(1, n)
