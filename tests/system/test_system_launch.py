"""The launched swarm: SITL + one process per agent over MAVLink/UDP and Zenoh.

Parity with the reference simulation, consensus with the observer tracking the injected wind
and its negative control, both autopilot personalities, real time, and no orphan process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from system_testlib import FAST_SETUP, processes_with, wait_for

from swarm_ctl import config, report, sim
from swarm_ctl.launch import launch, merge
from swarm_ctl.logio import read_csv

pytestmark = pytest.mark.timeout(180)


def run(tmp_path: Path, port_offset: int, **kw) -> tuple[dict, config.Scenario]:
    over = config.merge(FAST_SETUP, kw.pop("overrides", {}))
    m = launch("paper", tmp_path, port_offset=port_offset, overrides=over, figures=False,
               quiet=True, **kw)  # fmt: skip
    assert not m["failed"], m
    return m, config.load(tmp_path / "scenario.toml")


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_lockstep_launch_reproduces_the_reference_simulation(tmp_path, port_offset, personality):
    """The same agent code flies both personalities, and the MAVLink + Zenoh run equals the
    in-process reference with the float32 wire model (≤ 1e-6) and the float64 one (≤ 1e-3)."""
    m, sc = run(tmp_path, port_offset, duration_s=1.5, personality=personality)
    assert m["lockstep"]["deterministic"], m["lockstep"]  # else the comparison below fails: why
    assert report.lockstep_line(m).startswith("lock-step: every tick answered")
    got = merge(sc, tmp_path)
    assert got.pose.shape[0] == sc.steps == 300 and np.isfinite(got.pose).all()
    ref32 = sim.simulate(sc, wire_float32=True)
    ref64 = sim.simulate(sc, wire_float32=False)
    assert np.max(np.abs(got.pose - ref32.pose)) <= 1e-6
    assert np.max(np.abs(got.d_hat - ref32.d_hat)) <= 1e-6
    assert np.max(np.abs(got.pose - ref64.pose)) <= 1e-3
    # premise: the vehicles moved and the wind was on
    assert np.abs(got.pose[-1, 0, 1:, :2] - got.pose[0, 0, 1:, :2]).max() > 0.5
    assert np.abs(got.d[:, 0, 1:]).max() > 1.0
    # the run directory holds what it should
    for f in ("trajectory.csv", "metrics.json", "scenario.toml", "sitl.toml", "sitl/plant.csv"):
        assert (tmp_path / f).exists(), f
    assert len(list((tmp_path / "sitl").glob("vehicle*.tlog"))) == sc.n + 1
    assert set(m["agents"]) == {"0", "1", "2", "3"}
    assert all(a["missed_ticks"] == 0 and a["steps"] == sc.steps for a in m["agents"].values())
    # a follower's wait for its neighbours is part of its control latency, tick by tick
    for i in ("1", "2", "3"):
        a = m["agents"][i]
        assert 0.0 <= a["nbr_wait_p50_s"] <= a["latency_p50_s"], a
        assert a["nbr_wait_p50_s"] <= a["nbr_wait_p99_s"] <= a["latency_p99_s"], a
    # the agents' learnt weights reach metrics.json: the reference's, as the poses are
    np.testing.assert_allclose(got.final_w_c, ref32.final_w_c, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.final_w_a, ref32.final_w_a, rtol=1e-9, atol=1e-12)
    assert not np.allclose(got.final_w_a, sim.simulate(sc, steps=1).final_w_a)  # premise: learnt
    assert set(m["learning_metrics"]) == {"1", "2", "3"}
    assert all(v["actor_dist"] > 0 for v in m["learning_metrics"].values())


def test_agents_per_process_launch_reproduces_the_reference_simulation(tmp_path, port_offset):
    """``--agents-per-process 2``: two processes fly the four agents (their followers stepped
    one by one, fewer than agent.BATCH_MIN_FOLLOWERS; a gradient actor); the flight is still
    the reference's."""
    over = {"controller": {"preset": "corrected"}}
    m, sc = run(tmp_path, port_offset, duration_s=1.0, overrides=over, agents_per_process=2)
    assert m["lockstep"]["deterministic"], m["lockstep"]
    logs = sorted(p.name for p in (tmp_path / "logs").glob("agent*.log"))
    assert logs == ["agents0-1.log", "agents2-3.log"]
    assert {a["agents_in_process"] for a in m["agents"].values()} == {2}
    # a process-mate's states in memory, the other process's over Zenoh
    for i in range(1, sc.n + 1):
        mates = {0, 1} if i < 2 else {2, 3}
        local = sorted(j for j, _ in sc.graph.in_neighbours(i) if j in mates)
        assert m["agents"][str(i)]["in_process_neighbours"] == local
    assert any(m["agents"][str(i)]["in_process_neighbours"] for i in range(1, sc.n + 1))
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert got.pose.shape == ref.pose.shape and np.isfinite(got.pose).all()
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert np.max(np.abs(got.d_hat - ref.d_hat)) <= 1e-6
    np.testing.assert_allclose(got.final_w_a, ref.final_w_a, rtol=1e-9, atol=1e-12)
    assert np.abs(got.pose[-1, 0, 1:, :2] - got.pose[0, 0, 1:, :2]).max() > 0.3  # it flew


def test_launched_swarm_reaches_consensus_and_its_negative_control_does_not(tmp_path, port_offset):
    """μ = 0.999 (a 1 s horizon) converges within the run; without the wind compensation (the
    reference of the same scenario) the followers trail the leader by most of a metre."""
    fast = {"learning": {"mu": 0.999, "init": "riccati", "actor_gain_scale": 1.0}}
    m, sc = run(tmp_path / "on", port_offset, duration_s=12.0, overrides=fast)
    # where the CPU went per tick of the flight: every process of the run, each busy
    budget = m["cpu_per_tick"]
    assert set(budget["processes"]) == {"sitl", "router", "agent0", "agent1", "agent2", "agent3"}
    assert all(us > 0 for us in budget["processes"].values()), budget
    assert budget["ticks"] >= 1000, budget
    res = merge(sc, tmp_path / "on")
    rel = res.pose[-1, 0, 1:, :2] - res.pose[-1, 0, :1, :2]
    assert np.linalg.norm(rel, axis=1).max() < 0.05
    # the INESO tracks the wind that the SITL injected (plant log), after its transient
    late = res.t_s > 5.0
    err = np.linalg.norm(res.d[late, 0, 1:] - res.d_hat[late, 0], axis=-1)
    assert np.abs(res.d[:, 0, 1:]).max() > 1.0  # premise: the disturbance was applied
    assert np.sqrt(np.mean(err**2)) < 0.02
    # the negative control in the reference, which a lock-step launch equals (the parity
    # tests above): the same scenario without the compensation
    off = config.load(tmp_path / "on" / "scenario.toml", {"controller": {"compensate": False}})
    res2 = sim.simulate(off, wire_float32=True)
    rel2 = res2.pose[-1, 0, 1:, :2] - res2.pose[-1, 0, :1, :2]
    assert np.linalg.norm(rel2, axis=1).min() > 0.3


def test_realtime_launch_records_latency_ages_and_missed_ticks(tmp_path, port_offset):
    m, sc = run(tmp_path, port_offset, duration_s=2.0, realtime=True)
    assert m["realtime"] is True
    for i in range(1, sc.n + 1):
        a = m["agents"][str(i)]
        # real time skips ticks; how many is the machine's (130 of 400 at load 14 on 2
        # cores): the subject here is that the records agree, on enough rows to judge
        assert a["steps"] >= 40
        assert a["latency_p50_s"] > 0 and a["age_p99_s"] >= 0
        cols, rows = read_csv(tmp_path / f"agent{i}.csv")
        assert {"latency_s", "max_nbr_age_s", "nbr_ages_s"} <= set(cols)
        assert np.all(rows[:, cols.index("latency_s")] > 0)
        # the summary's counts are the log's: one row per tick acted on, a missed tick per
        # gap in the vehicle's tick stamps
        ticks = rows[:, cols.index("tick")].astype(int)
        assert a["steps"] == len(ticks)
        assert a["missed_ticks"] == int(np.sum(np.diff(ticks) - 1))
    assert np.isfinite(merge(sc, tmp_path).pose[:, 0, 0]).any()


# what a killed launcher leaves behind must be gone within this (wall s): the agents give up on
# a silent vehicle after swarm.sample_timeout_s (5 s) of silence, then exit (docs/shutdown.md);
# measured 5.2-7.7 s, also with two CPU hogs, once 15 s at load 11. The bound is the agents'
# own 30 s stop deadline plus time to exit on a loaded machine; that the deadline did not have
# to end anything is checked separately (its "still running" line in the agents' logs)
ORPHAN_BOUND_S = 45.0


def _child_name(cmd: str) -> str | None:
    """The child a command line belongs to: "router", "sitl", "agent<i>" (None: other)."""
    name = next((w for w in ("router", "sitl") if w in cmd), None)
    if name is None and " --id " in cmd:
        name = "agent" + cmd.split(" --id ")[1].split()[0]
    return name


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _describe(pids: list[int], out: Path) -> str:
    """Which processes survived and where each is stuck: its command line, kernel state and
    wait channel, its Python stack (py-spy, if installed) and the tail of its run log."""
    import shutil

    spy = shutil.which("py-spy")
    parts = []
    for pid in pids:
        proc = Path(f"/proc/{pid}")
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next(ln for ln in (proc / "status").read_text().splitlines()
                         if ln.startswith("State:"))  # fmt: skip
            wchan = (proc / "wchan").read_text()
        except (OSError, StopIteration):
            parts.append(f"pid {pid}: ended while being described")
            continue
        name = _child_name(cmd)
        text = f"pid {pid} ({name or '?'}): {cmd.strip()}\n  {state}, wchan {wchan}"
        if spy:  # the main thread's stack, the other threads by name
            r = subprocess.run([spy, "dump", "--pid", str(pid)], capture_output=True, text=True,
                               timeout=30, check=False)  # fmt: skip
            threads = (r.stdout or r.stderr).split("\nThread ")[1:] or [r.stderr.strip()]
            main = [t for t in threads if '"MainThread"' in t]
            others = [t.split("\n")[0] for t in threads if '"MainThread"' not in t]
            text += "\n  main thread:\n" + "".join(main).rstrip().split("\n", 1)[-1]
            text += "\n  other threads: " + "; ".join(others)
        log = out / "logs" / f"{name}.log"
        if name and log.exists():
            tail = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
            text += "\n  log tail:\n    " + "\n    ".join(tail[-8:] or ["(empty)"])
        parts.append(text)
    return "\n".join(parts)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_killing_the_launcher_leaves_no_process_behind(tmp_path, port_offset, sig):
    """SIGTERM: the launcher lands the vehicles and stops its children. SIGKILL: the children
    get SIGTERM from the kernel (PR_SET_PDEATHSIG); the router and the SITL stop at once and
    each agent gives up on its vanished vehicle after its silence timeout, also when the
    kill comes while it waits at the start barrier (its first tick: a 60 s wait otherwise).
    Every process of the run must be gone within ORPHAN_BOUND_S; a failure names the
    survivors and shows where they are stuck."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", "paper", "--out", str(out),
           "--duration", "60", "--port-offset", str(port_offset), "--no-figures",
           "--agents-per-process", "1"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_for(lambda: (out / "agent1.csv").exists(), 60), "the run never started"
        children = {
            p: _child_name(_cmdline(p)) for p in processes_with(str(out), skip_launcher=True)
        }
        # the Zenoh router + SITL + 4 agents (the launcher excluded)
        assert len(children) == 6, _describe(list(children), out)
        proc.send_signal(sig)
        proc.wait(30)
        t_kill = time.monotonic()
        ended: dict[str, float] = {}  # child -> s after the launcher ended (a zombie is ended)

        def all_ended() -> bool:
            alive = set(processes_with(str(out), skip_launcher=True))
            for p, name in children.items():
                if p not in alive and name not in ended:
                    ended[name] = time.monotonic() - t_kill
            return not alive

        gone = wait_for(all_ended, ORPHAN_BOUND_S)
        left = processes_with(str(out), skip_launcher=True)
        assert gone and not left, (
            f"{len(left)} processes of the run alive {ORPHAN_BOUND_S:g} s after the launcher "
            f"ended:\n{_describe(left, out)}"
        )
        # each ended by design, not by its stop deadline (swarm_common.stopping)
        for log in (out / "logs").glob("*.log"):
            stuck = [
                ln for ln in log.read_text(errors="replace").splitlines() if "still running" in ln
            ]
            assert not stuck, f"{log.name}: {stuck}"
        print(f"{sig.name}: the last child ended {max(ended.values()):.2f} s after the launcher ("
              + ", ".join(f"{n} {t:.2f} s" for n, t in sorted(ended.items(), key=lambda x: x[1]))
              + ")")  # fmt: skip
        if sig == signal.SIGTERM:
            assert proc.returncode == 130  # interrupted (the vehicles landed first)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in processes_with(str(out), skip_launcher=True):
            os.kill(pid, signal.SIGKILL)
