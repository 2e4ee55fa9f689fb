"""The launcher's CPU budget (``launch.CpuBudget``): CPU seconds of real child processes per
tick of the flight window, from /proc."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from swarm_ctl.launch import Child, CpuBudget

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")

# burns `cpu` seconds of its own CPU time (whatever the machine's load), then sleeps
BURN = (
    "import sys, time\n"
    "cpu = float(sys.argv[1])\n"
    "sys.stdout.write('ready\\n'); sys.stdout.flush(); sys.stdin.readline()\n"
    "while time.process_time() < cpu: pass\n"
    "sys.stdout.write('done\\n'); sys.stdout.flush(); time.sleep(30)\n"
)


def _child(name: str, cpu_s: float) -> Child:
    proc = subprocess.Popen([sys.executable, "-c", BURN, str(cpu_s)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout.readline() == "ready\n"
    return Child(name, proc, Path("/dev/null"))


def test_the_budget_is_each_process_cpu_time_per_tick_of_the_window():
    busy, idle = _child("busy", 0.6), _child("idle", 0.0)
    try:
        budget = CpuBudget()
        budget.sample(0, 1000, [busy, idle])  # not flying yet: ignored
        assert budget.first is None
        budget.sample(100, 1000, [busy, idle])
        for c in (busy, idle):
            c.proc.stdin.write("go\n")
            c.proc.stdin.flush()
            assert c.proc.stdout.readline() == "done\n"
        assert budget.per_tick() is None  # one look is no window
        budget.sample(999, 1000, [busy, idle])  # the last tick: processes may be landing
        assert budget.last is None
        budget.sample(400, 1000, [busy, idle])
        got = budget.per_tick()
        assert got["ticks"] == 300
        per = got["processes"]
        # 0.6 s less what the interpreter had used at the first look, over 300 ticks
        assert 1500 <= per["busy"] <= 2000, per
        assert per["idle"] <= 100, per
        assert got["total_us"] == pytest.approx(per["busy"] + per["idle"], abs=0.2)
        assert budget.per_tick(min_ticks=301) is None  # too short a window
    finally:
        for c in (busy, idle):
            c.proc.kill()
            c.proc.wait()


def test_a_process_gone_before_the_last_look_is_left_out():
    a, b = _child("a", 0.0), _child("b", 0.0)
    try:
        budget = CpuBudget()
        budget.sample(10, 1000, [a, b])
        b.proc.kill()
        b.proc.wait()
        budget.sample(500, 1000, [a, b])
        assert set(budget.per_tick()["processes"]) == {"a"}
    finally:
        for c in (a, b):
            c.proc.kill()
            c.proc.wait()
