"""Agents in separate network namespaces joined by a veth pair, with `tc netem` loss and
delay where the kernel has it. Needs root; skips with the reason where the kernel refuses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from system_testlib import netns_available, sh, veth_namespaces

pytestmark = pytest.mark.timeout(120)

HERE = Path(__file__).resolve().parent
NS = ("swctl_a", "swctl_b")
IPS = ("10.231.7.1", "10.231.7.2")


def netem_available(dev: str, ns: str) -> str | None:
    r = sh("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem",
           "delay", "1ms", check=False)  # fmt: skip
    if r.returncode != 0:
        return f"this kernel has no tc netem ({r.stderr.strip()})"
    sh("ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root", check=False)
    return None


@pytest.fixture
def veth_pair():
    reason = netns_available()
    if reason:
        pytest.skip(reason)
    with veth_namespaces(NS, ("swctl_va", "swctl_vb"), IPS):
        yield


def exchange(count: int) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    peer = [sys.executable, str(HERE / "netns_peer.py")]
    recv = subprocess.Popen(["ip", "netns", "exec", NS[1], *peer, "recv", IPS[1], IPS[0],
                             str(count)], stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
    send = subprocess.Popen(["ip", "netns", "exec", NS[0], *peer, "send", IPS[0], IPS[1],
                             str(count)], stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
    try:
        out, _ = recv.communicate(timeout=60)
        send.wait(30)
    finally:
        for p in (recv, send):
            if p.poll() is None:
                p.kill()
    assert send.returncode == 0
    return json.loads(out.strip().splitlines()[-1])


def test_agents_in_separate_namespaces_exchange_state_over_veth(veth_pair):
    res = exchange(400)
    # TCP loses nothing, but the receiver keeps only each neighbour's newest state: a receiver
    # off the CPU for a while (a loaded machine) skips the ticks that arrived meanwhile
    ticks = res["ticks"]
    assert ticks[-1] == 399 and ticks == sorted(set(ticks)) and len(ticks) >= 200, ticks
    assert np.median(res["latency_s"]) < 1.0  # stamped by the sender: a sanity bound, no bench


@pytest.mark.parametrize(("loss", "delay_ms"), [(0.05, 20), (0.20, 100)])
def test_netem_loss_and_delay_between_namespaces(veth_pair, loss, delay_ms):
    reason = netem_available("swctl_va", NS[0])
    if reason:
        pytest.skip(reason)
    sh("ip", "netns", "exec", NS[0], "tc", "qdisc", "add", "dev", "swctl_va", "root", "netem",
       "loss", f"{100 * loss:g}%", "delay", f"{delay_ms}ms")  # fmt: skip
    res = exchange(400)
    # over TCP a lost segment is retransmitted: loss shows as extra delay, never as a gap
    assert np.median(res["latency_s"]) >= delay_ms / 1000.0
    assert len(res["ticks"]) > 0
