"""Both real drivers of the SITL's clock, the UDP server (``Sitl``) and the in-process world of
the agent tests (``tests/sim_world.py``: ``SimWorld``), run one scenario of held, resent, timed-out
and released ticks and end in the same state as the socket-free core driven by the rule:

the start barrier waits for a silent vehicle (its sample is sent again meanwhile) and times
out; the silent vehicle then holds two ticks until each times out and it is dropped; the
other vehicle releases the rest alone. Before the clock was one implementation the in-process
copy never resent the barrier's sample, which this test would have caught.

Timing: each held tick lasts a timeout (wall time) while vehicle 0 answers within it; the
bounds are generous (0.8 s for an answer) and nothing waits by sleeping."""

from __future__ import annotations

import dataclasses
import socket
import time

import numpy as np
import pytest
from sim_world import SimWorld
from sitl_testlib import Client, ardupilot_airborne, lockstep_config, run_until

from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from sitl_sim.server import Sitl

T = 0.005
AFTER_BARRIER = 8  # ticks flown after the barrier
LPN = 32  # LOCAL_POSITION_NED


def _config(remote_ports=(None, None)):
    cfg = lockstep_config(
        2, dt_s=T, gcs_enabled=False, api_local_port_base=0, start_barrier_s=2.0,
        start_barrier_timeout_s=1.2, lockstep_timeout_s=0.8, lockstep_drop_after=2,
    )  # fmt: skip
    vehicles = tuple(
        dataclasses.replace(v, api_remote_port=p) if p is not None else v
        for v, p in zip(cfg.vehicles, remote_ports, strict=True)
    )
    return dataclasses.replace(cfg, vehicles=vehicles)


def _set_up(core: SitlCore) -> tuple[Client, Client]:
    """Socket-free, before any clock runs: both airborne, LOCAL_POSITION_NED every tick, the
    clock at the barrier, vehicle 1 under velocity control (an unstamped setpoint: it will be
    waited for, and never answers)."""
    clients = [ardupilot_airborne(core, i) for i in range(2)]
    for c in clients:
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, LPN, 5000)[0] == 0
    run_until(core, core.at_barrier)
    clients[1].setpoint(0.3, stamp=0)
    assert core.vehicles[1].velocity_controlled and core.waiting() == [0, 1]
    return clients[0], clients[1]


def _setpoint(c: Client, stamp: int) -> bytes:
    return c.pack(
        M.MAVLink_set_position_target_local_ned_message(
            stamp, c.target, 1, M.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0.1
        )
    )


def _reference() -> SitlCore:
    """The rule, without a clock: vehicle 0 answers every tick; the ticks vehicle 1 holds are
    advanced as timed out (the barrier, then two until it is dropped)."""
    core = SitlCore(_config())
    c0, _ = _set_up(core)
    nb = core.tick
    while core.tick < nb + AFTER_BARRIER:
        core.telemetry()
        core.handle(0, _setpoint(c0, core.stamp_ms))
        core.advance(timed_out=not core.released())
    return core


def _fly(core: SitlCore, ports, c0: Client, decoders, stop_at: int) -> list[list[int]]:
    """Answer every LOCAL_POSITION_NED stamp vehicle 0 gets, until the clock holds tick
    ``stop_at`` (never answered); returns the LOCAL_POSITION_NED stamps each vehicle got."""
    stamps: list[list[int]] = [[], []]
    answered: set[int] = set()
    end = time.monotonic() + 20.0
    while core.tick < stop_at:
        assert time.monotonic() < end, ("clock stuck", core.tick, stamps)
        for i, (send, recv) in enumerate(ports):
            for data in recv(0.01):
                for m in decoders[i].decode([data]):
                    if m.get_type() != "LOCAL_POSITION_NED":
                        continue
                    stamps[i].append(m.time_boot_ms)
                    tick = round(m.time_boot_ms / (T * 1000))
                    if i == 0 and m.time_boot_ms not in answered and tick < stop_at:
                        answered.add(m.time_boot_ms)
                        send(_setpoint(c0, m.time_boot_ms))
    return stamps


def _udp_ports(socks, sitl: Sitl):
    def port(i):
        s = socks[i]
        addr = sitl.api_address(i)

        def recv(timeout: float) -> list[bytes]:
            s.settimeout(timeout)
            out = []
            try:
                while True:
                    out.append(s.recvfrom(65535)[0])
                    s.settimeout(0.0)
            except (BlockingIOError, TimeoutError):
                return out

        return (lambda b: s.sendto(b, addr)), recv

    return [port(0), port(1)]


def _sim_ports(world: SimWorld):
    def port(i):
        wire = world.wires[i]

        def recv(timeout: float) -> list[bytes]:
            out = []
            if wire.select(timeout):
                while data := wire.recv():
                    out.append(data)
            return out

        return wire.write, recv

    return [port(0), port(1)]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("backend", ["udp", "sim"])
def test_both_loops_hold_resend_time_out_and_release_like_the_rule(backend):
    ref = _reference()
    decoders = [Client(ref, i) for i in range(2)]  # codecs only
    if backend == "udp":
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
        for s in socks:
            s.bind(("127.0.0.1", 0))
        driver = Sitl(_config(tuple(s.getsockname()[1] for s in socks)))
    else:
        socks = []
        driver = SimWorld(_config())
    core = driver.core
    c0, _ = _set_up(core)
    nb = core.tick
    stop_at = nb + AFTER_BARRIER
    assert ref.tick == stop_at
    try:
        driver.start()
        ports = _udp_ports(socks, driver) if backend == "udp" else _sim_ports(driver)
        stamps = _fly(core, ports, c0, decoders, stop_at)
    finally:
        driver.stop()
        for s in socks:
            s.close()
    assert driver.error is None, driver.error
    barrier_ms = round(nb * T * 1000)
    # premise: the barrier's sample reached vehicle 1 more than once (resent while it waited)
    assert core.counters["barrier_resends"] >= 1
    assert stamps[1].count(barrier_ms) >= 2, stamps[1][:10]
    assert core.tick == stop_at
    for name in ("barrier_timeouts", "lockstep_timeouts", "late_ticks"):
        assert core.counters[name] == ref.counters[name], name
    assert core.counters["barrier_timeouts"] == 1 and core.counters["lockstep_timeouts"] == 2
    for v, r in zip(core.vehicles, ref.vehicles, strict=True):
        for name in ("lockstep_missed", "lockstep_dropped"):
            assert v.counters[name] == r.counters[name], (v.index, name)
    assert core.vehicles[1].counters["lockstep_dropped"] == 1
    assert core.vehicles[0].counters["lockstep_missed"] == 0
    # the same ticks with the same commands: the plant is where the rule left it, bit for bit
    np.testing.assert_array_equal(core.state.pose, ref.state.pose)
