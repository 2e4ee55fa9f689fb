"""The launched swarm with MAVLink 2 signing (per-vehicle keys from a swarm secret) and Zenoh
mutual TLS + access control, flying while attackers send commands to a vehicle's port."""

from __future__ import annotations

import os
import re
import socket
import threading

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from system_testlib import FAST_SETUP

from swarm_ctl import config, sim
from swarm_ctl.launch import launch, merge

pytestmark = pytest.mark.timeout(180)


def attacker(port: int, stop: threading.Event, key: bytes | None, sent: list[int]) -> None:
    """Disarm / land / zero-velocity commands for vehicle sysid 2 on its SITL port, unsigned
    or signed with a wrong key, posing as the agent's MAVLink ids."""
    m = mav2.MAVLink(None, srcSystem=keys_agent_sysid(1), srcComponent=191)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = 7
    msgs = [
        mav2.MAVLink_command_long_message(2, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),  # force disarm
        mav2.MAVLink_command_long_message(2, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0),  # land
        mav2.MAVLink_set_position_target_local_ned_message(
            0, 2, 1, 8, 1479, 0, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 1.0
        ),
    ]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        i = 0
        while not stop.wait(0.002):
            s.sendto(msgs[i % len(msgs)].pack(m), ("127.0.0.1", port))
            i += 1
    sent.append(i)


def keys_agent_sysid(agent_id: int) -> int:
    from swarm_ctl.vehicle_link import agent_source_system

    return agent_source_system(agent_id)


def test_signed_tls_swarm_flies_unchanged_under_attack(tmp_path, port_offset):
    secret = tmp_path / "swarm.secret"
    secret.write_text(os.urandom(32).hex() + "\n")
    os.chmod(secret, 0o600)
    over = config.merge(FAST_SETUP, {"swarm": {"signing_secret_file": str(secret),
                                               "zenoh_tls": True}})  # fmt: skip
    stop = threading.Event()
    sent: list[int] = []
    sitl_port = config.SwarmConfig().sitl_port_base + port_offset + 1  # vehicle 1 = sysid 2
    threads = [
        threading.Thread(target=attacker, args=(sitl_port, stop, key, sent), daemon=True)
        for key in (None, os.urandom(32))
    ]
    for t in threads:
        t.start()
    try:
        m = launch("paper", tmp_path / "run", port_offset=port_offset, overrides=over,
                   duration_s=1.5, figures=False, quiet=True, view_port=0)  # fmt: skip
    finally:
        stop.set()
        for t in threads:
            t.join(5)
    assert not m["failed"], m
    assert sum(sent) > 1000  # premise: the attack really ran
    sc = config.load(tmp_path / "run" / "scenario.toml")
    assert sc.swarm.zenoh_tls and (tmp_path / "run" / "pki" / "ca.crt").exists()
    got = merge(sc, tmp_path / "run")
    ref = sim.simulate(sc, wire_float32=True)
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6  # flown exactly as without attackers
    log = (tmp_path / "run" / "logs" / "sitl.log").read_text()
    assert "signing on" in log
    # the SITL counted the attacker's frames as rejected (its final stats line)
    stats = log.splitlines()[-1]
    assert "rx_bad_signature" in stats or "rx_unsigned" in stats, stats
    # ... and the run's metrics say so, by reason (the summary's "refused:" line)
    rej = m["rejected_mavlink"]["by_sitl"]
    assert rej.get("unsigned", 0) > 0 and rej.get("bad_signature", 0) > 0, rej
    # the live view joined the TLS swarm with its own certificate (pki/viewer.crt): every
    # agent's states and view reports reached it through the ACL
    view = (tmp_path / "run" / "logs" / "view.log").read_text()
    got_line = re.search(r"view: received (\d+) states from agents (.*) and (\d+) view", view)
    assert got_line, view
    assert got_line.group(2) == "0, 1, 2, 3" and int(got_line.group(3)) > 0, got_line.group(0)
    assert oct(os.stat(tmp_path / "run" / "sitl.toml").st_mode & 0o777) == "0o600"
    assert secret.read_text().strip() not in (tmp_path / "run" / "sitl.toml").read_text()
