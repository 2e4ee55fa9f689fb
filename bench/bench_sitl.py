"""Lock-step cost of the SITL's tick for 1, 4 and 16 vehicles.

- in-process: SitlCore driven directly in the launcher's configuration (LOCAL_POSITION_NED +
  ATTITUDE at 200 Hz on every API link as an agent requests them, the other telemetry at the
  personality's default rates on the API and GCS links, one velocity setpoint per vehicle per
  tick encoded beforehand and decoded by the vehicle, one batched plant step per tick), with
  the launcher's logs off and on: CPU µs per tick and per vehicle-tick (best of 5 slices);
- UDP: the ``sitl-sim`` CLI in its own process, one pymavlink ``udpin`` connection per vehicle
  in this process, each answering every tick's LOCAL_POSITION_NED (requested at 5000 µs, like
  an agent) with a stamped setpoint; besides the throughput (bound by this one Python client
  process) the SITL process's CPU time per tick (/proc, so Linux only) and its turnaround
  (last setpoint in -> next tick's telemetry out, from the SITL's own stats).

Usage: python bench/bench_sitl.py [--ticks N] [--udp-ticks N] [--personality ardupilot|px4]
                                  [--sizes 1,4,16] [--no-udp]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from sitl_sim.config import SitlConfig  # noqa: E402
from sitl_sim.core import SitlCore  # noqa: E402
from sitl_sim.mav import M, stamp_ms  # noqa: E402

T = 0.005


def _client(sysid: int = 255):
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return mav


def _pack(mav, msg) -> bytes:
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def _airborne(core: SitlCore, personality: str) -> list:
    clients = []
    for v in core.vehicles:
        mav = _client()
        i, sysid = v.index, v.sysid

        def cmd(c, *p, mav=mav, i=i, sysid=sysid):
            p = [*p, *([0.0] * (7 - len(p)))]
            core.handle(i, _pack(mav, M.MAVLink_command_long_message(sysid, 1, c, 0, *p)))

        if personality == "ardupilot":
            cmd(176, 1, 4)
            cmd(400, 1)
            cmd(22, 0, 0, 0, 0, 0, 0, 1.0)
        else:
            v.params["MIS_TAKEOFF_ALT"] = 1.0
            cmd(400, 1)
            cmd(22, *([float("nan")] * 7))
        clients.append(mav)
    while any(v.takeoff_active or not v.in_air for v in core.vehicles):
        core.advance()
    if personality == "px4":
        for _ in range(100):
            _setpoints(core, clients)
            core.advance()
        for v, mav in zip(core.vehicles, clients, strict=True):
            m = M.MAVLink_command_long_message(v.sysid, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0)
            core.handle(v.index, _pack(mav, m))
    _setpoints(core, clients)
    core.advance()
    assert core.gated() == [v.index for v in core.vehicles]
    return clients


def _setpoint_frame(mav, stamp: int, sysid: int) -> bytes:
    """An agent's setpoint: BODY_NED forward 1 m/s, yaw rate 0.1 rad/s, stamped ``stamp``."""
    m = M.MAVLink_set_position_target_local_ned_message(
        stamp, sysid, 1, 8, 1479, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0.1
    )
    return _pack(mav, m)


def _setpoints(core: SitlCore, clients: list) -> None:
    for v, mav in zip(core.vehicles, clients, strict=True):
        core.handle(v.index, _setpoint_frame(mav, core.stamp_ms, v.sysid))


def bench_in_process(n: int, ticks: int, personality: str, logs: bool) -> tuple[float, dict]:
    """µs per tick of SitlCore in the launcher's configuration: lock-step opted in, the
    paper's unicycle frame, the shared GCS link on, LOCAL_POSITION_NED + ATTITUDE requested
    at 5000 µs on every API link (as an agent does) and, with ``logs``, the launcher's logs
    (.tlog per vehicle and link with "sim" stamps, plant.csv)."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SitlConfig.fleet(
            n,
            personality,
            dt_s=T,
            clock="lockstep",
            frame="unicycle",
            log_dir=str(Path(tmp) / "logs") if logs else None,
            tlog_timestamps="sim",
        )
        core = SitlCore(cfg)
        try:
            clients = _airborne(core, personality)
            for v, mav in zip(core.vehicles, clients, strict=True):
                for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
                    m = M.MAVLink_command_long_message(
                        v.sysid, 1, 511, 0, msg_id, 5000, 0, 0, 0, 0, 0
                    )
                    core.handle(v.index, _pack(mav, m))
            # the agents' setpoints are encoded before timing: only the simulator is measured
            pre = [
                [
                    _setpoint_frame(mav, stamp_ms(core.tick + k, T), v.sysid)
                    for v, mav in zip(core.vehicles, clients, strict=True)
                ]
                for k in range(ticks)
            ]
            handle = core.handle
            frames = 0
            # CPU time of this process (less sensitive than wall time to other processes on a
            # busy machine); the best of 5 equal slices of the run
            best = float("inf")
            per = max(ticks // 5, 1)
            for part in range(0, ticks - per + 1, per):
                c0 = time.process_time()
                for k in range(part, part + per):
                    api, gcs = core.telemetry()
                    frames += sum(len(a) for a in api) + len(gcs)
                    for i, f in enumerate(pre[k]):
                        handle(i, f)
                    if not core.released():
                        raise RuntimeError("lock-step gate not released")
                    core.advance()
                best = min(best, (time.process_time() - c0) / per)
            done = part + per
            accepted = sum(v.counters["sp_accepted"] for v in core.vehicles)
        finally:
            core.close()
    if accepted < n * done:
        raise RuntimeError(f"only {accepted} of {n * done} setpoints accepted")
    return best * 1e6, {"frames_per_tick": frames / done}


def bench_udp(n: int, ticks: int, personality: str) -> tuple[float, dict]:
    conns = [
        mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        for _ in range(n)
    ]
    ports = [c.port.getsockname()[1] for c in conns]
    vehicles = "".join(
        f"[[sitl.vehicle]]\npose = [{5.0 * i}, 0.0, 0.0]\napi_remote_port = {p}\n"
        for i, p in enumerate(ports)
    )
    cfg_text = (
        f"[sitl]\ncount = {n}\npersonality = '{personality}'\ndt_s = {T}\n"
        "clock = 'lockstep'\nframe = 'unicycle'\n"
        "lockstep_timeout_s = 1.0\n[sitl.ports]\napi_local_base = 0\ngcs = false\n" + vehicles
    )
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as fh:
        fh.write(cfg_text)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_sim", fh.name],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for c in conns:
            if c.wait_heartbeat(timeout=30) is None:
                raise RuntimeError("no heartbeat")

        def cmd(c, command, *p):
            p = [*p, *([0.0] * (7 - len(p)))]
            c.mav.command_long_send(c.target_system, 1, command, 0, *p)
            while True:
                m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
                if m is None:
                    raise RuntimeError(f"no ack for {command}")
                if m.command == command:
                    return m.result

        for c in conns:
            for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
                cmd(c, 511, msg_id, 5000)
            if personality == "ardupilot":
                cmd(c, 176, 1, 4)
                cmd(c, 400, 1)
                cmd(c, 22, 0, 0, 0, 0, 0, 0, 0.5)
            else:
                c.mav.param_set_send(c.target_system, 1, b"MIS_TAKEOFF_ALT", 0.5, 9)
                cmd(c, 400, 1)
                cmd(c, 22, *([float("nan")] * 7))
        for c in conns:
            while True:
                m = c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
                if m.z <= -0.5 + 1e-6:
                    break

        def answer(c):
            """Answer the newest LOCAL_POSITION_NED (drop older ones queued meanwhile)."""
            m = c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            if m is None:
                raise RuntimeError("telemetry stopped")
            while (newer := c.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
                m = newer
            c.mav.set_position_target_local_ned_send(
                m.time_boot_ms, c.target_system, 1, 8, 1479, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0.1
            )
            return m.time_boot_ms

        if personality == "px4":
            for _ in range(60):
                for c in conns:
                    answer(c)
            for c in conns:
                c.mav.command_long_send(c.target_system, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0)
        for _ in range(50):  # settle into lock-step
            for c in conns:
                answer(c)
        cpu0 = _cpu_s(proc.pid)
        t0 = time.perf_counter()
        first = last = None
        for _ in range(ticks):
            for c in conns:
                s = answer(c)
                first = s if first is None else first
                last = s
        dt = time.perf_counter() - t0
        cpu = _cpu_s(proc.pid) - cpu0
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
        os.unlink(fh.name)
        for c in conns:
            c.close()
    stats = json.loads(out.strip().splitlines()[-1].split("stopped ", 1)[1])
    sim_ticks = round((last - first) / (T * 1000)) + 1
    return n * ticks / dt, {
        "sim_ticks": sim_ticks,
        "timeouts": stats["fleet"].get("lockstep_timeouts", 0),
        "x_realtime": sim_ticks * T / dt,
        "sitl_cpu_us_per_tick": cpu / sim_ticks * 1e6,
        "turnaround_us": (stats.get("loop") or {}).get("turnaround_us_mean") or float("nan"),
        "sitl_ticks_total": stats["tick"],
    }


def _cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far, s (Linux /proc; 10 ms resolution)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--udp-ticks", type=int, default=1000)
    ap.add_argument("--personality", choices=("ardupilot", "px4"), default=None)
    ap.add_argument("--sizes", default="1,4,16", help="fleet sizes, comma-separated")
    ap.add_argument("--no-udp", action="store_true", help="in-process figures only")
    args = ap.parse_args(argv)
    personalities = [args.personality] if args.personality else ["ardupilot", "px4"]
    sizes = [int(x) for x in args.sizes.split(",") if x]
    print(
        f"sitl_sim lock-step benchmark, T = {T} s, LOCAL_POSITION_NED + ATTITUDE at 200 Hz, "
        f"other telemetry at default rates; load {os.getloadavg()[0]:.2f}"
    )
    for pers in personalities:
        for n in sizes:
            for logs in (False, True):
                us, info = bench_in_process(n, args.ticks, pers, logs)
                print(
                    f"in-process {pers:9s} N={n:2d} logs {'on ' if logs else 'off'}: "
                    f"{us:8.1f} µs CPU/tick = {us / n:6.1f} µs per vehicle-tick"
                    f"  ({info['frames_per_tick']:.1f} frames/tick)"
                )
    for pers in personalities if not args.no_udp else ():
        for n in sizes:
            ticks = max(args.udp_ticks // n, 100)
            rate, info = bench_udp(n, ticks, pers)
            cpu = info["sitl_cpu_us_per_tick"]
            print(
                f"udp        {pers:9s} N={n:2d}: {rate:9.0f} vehicle-ticks/s"
                f"  ({info['x_realtime']:.1f}x real time, {info['timeouts']} timeouts;"
                f" SITL CPU {cpu:.0f} µs/tick = {cpu / n:.1f} µs per vehicle-tick,"
                f" turnaround {info['turnaround_us']:.0f} µs; {info['sitl_ticks_total']} ticks in all)"
            )
    print(f"load {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
