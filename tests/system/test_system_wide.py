"""A swarm past the old 31-vehicle cap on the wide port layout (docs/launch.md, "Ports and
instances"): the plain ``swarm-ctl launch --count 40`` (the default process shape) in
lock-step flies the reference simulation's run bit for bit (float32 wire), the reference flown
on reaches consensus, and a MAVLink client on the documented GCS port reaches vehicle 40
(sysid 41) by target_system while the swarm flies. Real processes, real UDP."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from ports_testlib import WIDE_OFFSETS
from pymavlink import mavutil
from system_testlib import FAST_SETUP

from swarm_common import portmap
from swarm_ctl import config, ports, report, sim
from swarm_ctl.launch import merge, scenario_data

pytestmark = pytest.mark.timeout(900)

COUNT = 40  # followers: 41 vehicles, past the narrow layout's 31
LAUNCH_S = 8.0  # the launched flight; the reference flies on to CONSENSUS_S
CONSENSUS_S = 25.0


def _wide_offset(sc_path: Path) -> int:
    """A port offset whose whole wide block is free now, below the ephemeral range (the
    session's grids of paper launches lie at lower offsets: ports_testlib.WIDE_OFFSETS)."""
    for off in WIDE_OFFSETS:
        sc = config.parse(scenario_data(sc_path, count=COUNT, port_offset=off)[1])
        if all(ports.port_free(proto, p) for _, proto, p in ports.needed_ports(sc)) and (
            ports.port_free("udp", sc.swarm.gcs_port)
        ):
            return off
    pytest.skip("no free block of wide-layout ports")


def test_forty_followers_fly_on_the_wide_ports_and_a_gcs_reaches_vehicle_40(tmp_path):
    # the fast set-up, its start late enough for the top of three formation layers (6 m)
    fast = config.merge(FAST_SETUP, {"swarm": {"start_s": 8.0}})
    data = config.merge(tomllib.loads(config.resolve("paper").read_text()), fast)
    sc_path = tmp_path / "paper_fast.toml"
    sc_path.write_text(config.dump_toml(data))
    off = _wide_offset(sc_path)
    gcs_port = 14540 + portmap.WIDE_GCS_OFFSET + off  # docs/launch.md: 15100 (+ offset)
    out = tmp_path / "run"
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=250)
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", str(sc_path), "--count", str(COUNT),
           "--topology", "tree", "--duration", str(LAUNCH_S), "--port-offset", str(off), "--out",
           str(out), "--no-figures"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip
    try:
        heard, answer, asked = set(), None, 0.0
        deadline = time.monotonic() + 600
        while (answer is None or len(heard) <= COUNT) and time.monotonic() < deadline:
            if proc.poll() is not None:
                break
            m = gcs.recv_match(blocking=True, timeout=1.0)
            if m is None:
                continue
            heard.add(m.get_srcSystem())
            if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == COUNT + 1:
                answer = m
            elif COUNT + 1 in heard and time.monotonic() - asked > 1.0:
                # vehicle 40 is up: ask it, by its sysid, who it is
                gcs.mav.param_request_read_send(COUNT + 1, 1, b"SYSID_THISMAV", -1)
                asked = time.monotonic()
        text, _ = proc.communicate(timeout=900)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        gcs.close()
    assert answer is not None, f"vehicle 40 did not answer on udp {gcs_port}; heard {heard}"
    assert answer.param_id == "SYSID_THISMAV" and answer.param_value == COUNT + 1
    assert heard >= set(range(1, COUNT + 2))  # every vehicle's stream on the one GCS port
    assert proc.returncode == 0, text
    assert "lock-step: every tick answered" in text, text
    m = json.loads((out / "metrics.json").read_text())
    assert len(m["agents"]) == COUNT + 1
    # the launched flight is the reference's, so the reference flown on says where it goes
    flown = config.load(out / "scenario.toml")
    got = merge(flown, out)
    ref = sim.simulate(flown, wire_float32=True)
    assert got.pose.shape == ref.pose.shape and np.isfinite(got.pose).all()
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert np.abs(got.pose[-1, 0, 1:, :2] - got.pose[0, 0, 1:, :2]).max() > 0.5  # they flew
    on = replace(flown, duration_s=CONSENSUS_S)
    line = report.verdict_line(report.run_metrics(sim.simulate(on, wire_float32=True)))
    assert line.startswith("consensus: reached at"), line
    sitl = tomllib.loads((out / "sitl.toml").read_text())["sitl"]["ports"]
    assert (sitl["api_remote_base"], sitl["api_local_base"]) == (14540 + off, 14800 + off)
    cpu = m.get("cpu_per_tick") or {}
    print(f"\n[wide] {COUNT + 1} vehicles, processes {sorted(cpu.get('processes', {}))}, "
          f"cpu {cpu.get('total_us')} µs/tick, wall {m.get('wall_s')} s, "
          f"load {os.getloadavg()[0]:.1f}")  # fmt: skip
