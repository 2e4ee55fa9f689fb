"""The CPU budget of a launch: CPU time each child process spends per tick of the flight."""

from __future__ import annotations

import os

from swarm_ctl.launch.children import Child

CPU_LOOK_S = 0.1  # the watch loop's looks at the children's CPU time during the flight


class CpuBudget:
    """CPU time each child process spends per tick of the flight (µs, user + system, all its
    threads, from /proc: Linux only), over the window between two of the watch loop's looks
    at the followers' logs: the first once the swarm has flown a tick, the last before any
    follower has flown its last (so no process is landing or gone yet).

    On a machine with C cores no run can be faster than C · T / (the total per tick): the
    ceiling a lock-step RTF is measured against (docs/scale.md)."""

    def __init__(self) -> None:
        self.first: tuple[int, dict[str, float]] | None = None
        self.last: tuple[int, dict[str, float]] | None = None
        self._hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

    def _read(self, pid: int) -> float | None:
        try:
            with open(f"/proc/{pid}/stat", "rb") as fh:
                fields = fh.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            return None
        return (int(fields[11]) + int(fields[12])) / self._hz  # utime + stime

    def sample(self, k: int, steps: int, children: list[Child]) -> None:
        """Look at every running child's CPU time now that the slowest follower is at tick k."""
        if k < 1 or k >= steps - 1:
            return
        cpu = {}
        for c in children:
            if c.proc.poll() is None:
                t = self._read(c.proc.pid)
                if t is not None:
                    cpu[c.name] = t
        if self.first is None:
            self.first = (k, cpu)
        else:
            self.last = (k, cpu)

    def per_tick(self, min_ticks: int = 100) -> dict | None:
        """{"ticks": window, "processes": {name: µs per tick}, "total_us": sum} or None (no
        window of ``min_ticks`` ticks, or no /proc)."""
        if self.first is None or self.last is None:
            return None
        (k0, c0), (k1, c1) = self.first, self.last
        if k1 - k0 < min_ticks:
            return None
        per = {n: round((c1[n] - c0[n]) / (k1 - k0) * 1e6, 1) for n in c1 if n in c0}
        if not per:
            return None
        return {"ticks": k1 - k0, "processes": per, "total_us": round(sum(per.values()), 1)}
