"""Zenoh fabric bench: the full mesh against a star over one router (docs/launch.md).

    python bench/bench_fabric.py [--idle 4,17,33] [--idle-s 5] [--launch 16,32] [--duration S]

1. Idle background: N agent processes open their transports (mesh: ``local_peer_config``;
   router: ``client_config`` to a ``transports.router`` process), wait for every other agent's
   liveliness, then publish nothing for ``--idle-s`` seconds. Per agent: CPU time (ms of CPU per
   second, from /proc/<pid>/stat utime + stime) and wake-ups per second (voluntary +
   involuntary context switches of all its threads, /proc/<pid>/task/*/status). The router's
   own cost is printed beside it (it is paid once per swarm, not per agent).
2. A lock-step launch of ``--launch`` vehicles per fabric (bench_swarm.py's scenario, same
   duration): the control loop's real-time factor (start-up excluded) and the launch's wall
   time.

The machine is shared: print ``uptime`` with the figures; no figure here is an assertion.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BASE_PORT = 27400
CLK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """utime + stime of process ``pid`` (all threads), seconds."""
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / CLK


def switches(pid: int) -> int:
    """Voluntary + involuntary context switches of every thread of ``pid``."""
    total = 0
    for t in Path(f"/proc/{pid}/task").iterdir():
        try:
            for line in (t / "status").read_text().splitlines():
                if line.startswith(("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")):
                    total += int(line.split()[1])
        except OSError:
            continue
    return total


def idle_agent(fabric: str, agent_id: int, n: int, base_port: int) -> int:
    """One idle agent process: open the transport, wait for everyone, print ``ready``, idle
    until SIGTERM."""
    from transports.zenoh_transport import ZenohTransport, client_config, local_peer_config

    ids = list(range(n))
    others = [j for j in ids if j != agent_id]
    if fabric == "mesh":
        conf = local_peer_config("bench", agent_id, base_port, ids)
    else:
        conf = client_config([f"tcp/127.0.0.1:{base_port}"])
    stop = False

    def on_term(*_):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    nb = [agent_id - 1] if agent_id else []  # a follower's subscription, as in the swarm
    with ZenohTransport("bench", agent_id, nb, conf) as t:
        got = t.wait_for_peers(others, timeout_s=120.0)
        print("ready" if set(got) >= set(others) else f"missing {set(others) - set(got)}",
              flush=True)  # fmt: skip
        while not stop:
            signal.pause()
    return 0


def measure_idle(fabric: str, n: int, idle_s: float) -> dict:
    """Start ``n`` idle agents (and a router for the star); CPU and wake-ups per second."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs: list[subprocess.Popen] = []
    router = None
    try:
        if fabric == "router":
            router = subprocess.Popen([sys.executable, "-m", "transports.router", "--listen",
                                       f"tcp/127.0.0.1:{BASE_PORT}"], env=env,
                                      stdout=subprocess.PIPE, text=True)  # fmt: skip
            assert router.stdout.readline().endswith(" up\n")
        for i in range(n):
            procs.append(subprocess.Popen(
                [sys.executable, __file__, "--idle-agent", fabric, str(i), str(n)],
                env=env, stdout=subprocess.PIPE, text=True))  # fmt: skip
        ready = [p.stdout.readline().strip() for p in procs]
        if any(r != "ready" for r in ready):
            return {"error": f"agents not ready: {[r for r in ready if r != 'ready'][:3]}"}
        time.sleep(1.0)  # let the start-up's declarations settle before the window
        pids = [p.pid for p in procs] + ([router.pid] if router else [])
        c0 = {p: cpu_s(p) for p in pids}
        s0 = {p: switches(p) for p in pids}
        t0 = time.monotonic()
        time.sleep(idle_s)  # the measurement window itself
        dt = time.monotonic() - t0
        c1 = {p: cpu_s(p) for p in pids}
        s1 = {p: switches(p) for p in pids}
        agents = [p.pid for p in procs]
        out = {
            "cpu_ms_s": 1e3 * sum(c1[p] - c0[p] for p in agents) / dt / n,
            "wakeups_s": sum(s1[p] - s0[p] for p in agents) / dt / n,
        }
        if router:
            out["router_cpu_ms_s"] = 1e3 * (c1[router.pid] - c0[router.pid]) / dt
            out["router_wakeups_s"] = (s1[router.pid] - s0[router.pid]) / dt
        return out
    finally:
        for p in [*procs, *([router] if router else [])]:
            p.send_signal(signal.SIGTERM)
        for p in [*procs, *([router] if router else [])]:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def measure_launch(fabric: str, n: int, duration_s: float) -> dict:
    """One lock-step launch of ``n`` vehicles over ``fabric``: RTF of the control loop."""
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "bench"))
    from bench_swarm import scenario_file  # the swarm bench's scenario: the same load

    from swarm_ctl.launch import launch

    over = {"swarm": {"zenoh_fabric": fabric}}
    with tempfile.TemporaryDirectory() as d:
        sc_path = scenario_file(n, Path(d))
        t0 = time.monotonic()
        m = launch(sc_path, Path(d) / "run", duration_s=duration_s, overrides=over,
                   figures=False, quiet=True, port_offset=11000 + (os.getpid() % 8) * 100)  # fmt: skip
        wall = time.monotonic() - t0
    if m.get("failed"):
        return {"error": f"failed: {m['failed']}"}
    return {"rtf": m.get("real_time_factor", float("nan")),
            "loop_s": m.get("loop_wall_s", float("nan")), "wall_s": wall}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--idle", default="4,17,33", help="agent counts for the idle measurement")
    p.add_argument("--idle-s", type=float, default=5.0, help="idle window, seconds")
    p.add_argument("--launch", default="16,32", help="vehicle counts of the launches ('' none)")
    p.add_argument("--duration", type=float, default=2.0, help="simulated seconds per launch")
    p.add_argument("--idle-agent", nargs=3, metavar=("FABRIC", "ID", "N"), help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.idle_agent:
        fab, i, n = a.idle_agent
        return idle_agent(fab, int(i), int(n), BASE_PORT)
    print(f"uptime: {os.getloadavg()}")
    print("| fabric | agents | CPU ms/s per agent | wake-ups/s per agent | router CPU ms/s | "
          "router wake-ups/s |\n|---|---|---|---|---|---|")  # fmt: skip
    for n in [int(x) for x in a.idle.split(",") if x]:
        for fab in ("mesh", "router"):
            r = measure_idle(fab, n, a.idle_s)
            if "error" in r:
                print(f"| {fab} | {n} | {r['error']} |||", flush=True)
                continue
            rc = f"{r['router_cpu_ms_s']:.1f}" if "router_cpu_ms_s" in r else "-"
            rw = f"{r['router_wakeups_s']:.0f}" if "router_wakeups_s" in r else "-"
            print(f"| {fab} | {n} | {r['cpu_ms_s']:.1f} | {r['wakeups_s']:.0f} | {rc} | {rw} |",
                  flush=True)  # fmt: skip
    if a.launch:
        print(f"\nuptime: {os.getloadavg()}")
        print("| fabric | vehicles | RTF | control loop s | launch wall s |\n|---|---|---|---|---|")
        for n in [int(x) for x in a.launch.split(",") if x]:
            for fab in ("mesh", "router"):
                r = measure_launch(fab, n, a.duration)
                if "error" in r:
                    print(f"| {fab} | {n} | {r['error']} |||", flush=True)
                    continue
                print(f"| {fab} | {n} | {r['rtf']:.2f}x | {r['loop_s']:.1f} | {r['wall_s']:.0f} |",
                      flush=True)  # fmt: skip
    print(f"uptime: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
