"""A swarm split over two hosts: two Linux network namespaces joined by a veth pair stand for
two machines. Host a runs the Zenoh router, the SITL (every vehicle) and agents 0, 1; host b
runs agents 2, 3; each is ``swarm-ctl launch SCENARIO --host NAME`` with the same scenario
file. The merged run (``swarm-ctl merge-hosts``) must equal the reference simulation. Needs
root and iproute2; skips with the reason where the kernel refuses namespaces."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import FAST_SETUP
from test_system_netem import netns_available, sh

from swarm_ctl import config, hosts, sim
from swarm_ctl.launch import merge, merge_hosts, scenario_data

pytestmark = pytest.mark.timeout(150)

REPO = Path(__file__).resolve().parents[2]
NS = ("swhost_a", "swhost_b")
IPS = ("10.231.9.1", "10.231.9.2")


@pytest.fixture
def two_hosts():
    """Namespaces ``swhost_a`` / ``swhost_b`` with 10.231.9.1 / .2 on a veth pair."""
    reason = netns_available()
    if reason:
        pytest.skip(reason)
    for ns in NS:
        sh("ip", "netns", "del", ns, check=False)
        sh("ip", "netns", "add", ns)
        sh("ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up")
    try:
        sh("ip", "link", "add", "swhost_va", "netns", NS[0], "type", "veth", "peer", "name",
           "swhost_vb", "netns", NS[1])  # fmt: skip
        for ns, dev, ip in zip(NS, ("swhost_va", "swhost_vb"), IPS, strict=True):
            sh("ip", "netns", "exec", ns, "ip", "addr", "add", f"{ip}/24", "dev", dev)
            sh("ip", "netns", "exec", ns, "ip", "link", "set", dev, "up")
        yield
    finally:
        for ns in NS:
            sh("ip", "netns", "del", ns, check=False)


def split_scenario(tmp_path: Path, port_offset: int, tls: bool) -> Path:
    """The paper's swarm (leader + 3 followers) split over the two namespaces."""
    over = config.merge(FAST_SETUP, {"swarm": {"zenoh_fabric": "router", "zenoh_tls": tls}})
    _, data = scenario_data("paper", duration_s=1.0, overrides=over, port_offset=port_offset)
    data["hosts"] = [
        {"name": "a", "address": IPS[0], "agents": [0, 1], "sitl": True, "router": True},
        {"name": "b", "address": IPS[1], "agents": [2, 3]},
    ]
    if tls:  # one CA for both hosts; the router's certificate names host a's address
        from transports.zenoh_security import make_local_pki

        make_local_pki(tmp_path / "pki", data["swarm"].get("swarm_id", "paper"), range(4),
                       router_hosts=[IPS[0]])  # fmt: skip
        data["swarm"]["zenoh_tls_dir"] = str(tmp_path / "pki")
    path = tmp_path / "split.toml"
    path.write_text(config.dump_toml(data))
    return path


def launch_in(ns: str, sc_path: Path, host: str, out: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "swarm_ctl", "launch", str(sc_path),
           "--host", host, "--out", str(out), "--no-figures"]  # fmt: skip
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip


@pytest.mark.parametrize("tls", [False, True], ids=["tcp", "mtls"])
def test_two_host_swarm_equals_the_reference(two_hosts, tmp_path, port_offset, tls):
    sc_path = split_scenario(tmp_path, port_offset, tls)
    procs = {h: launch_in(ns, sc_path, h, tmp_path / h) for h, ns in zip("ab", NS, strict=True)}
    outs = {}
    for h, p in procs.items():
        try:
            outs[h] = p.communicate(timeout=120)[0]
        except subprocess.TimeoutExpired:
            for q in procs.values():
                q.kill()
            raise
    for h, p in procs.items():
        assert p.returncode == 0, f"host {h}:\n{outs[h]}"
    assert "host b: its agents flew ['2', '3']" in outs["b"], outs["b"]
    # each host ran only its share: host b has no SITL and no router
    assert not (tmp_path / "b" / "sitl").exists() and not (tmp_path / "b" / "router.json5").exists()
    assert sorted(p.name for p in (tmp_path / "b").glob("agent?.csv")) == [
        "agent2.csv",
        "agent3.csv",
    ]
    router = json.loads((tmp_path / "a" / "router.json5").read_text().split("\n", 1)[1])
    proto = "tls" if tls else "tcp"
    assert router["listen"]["endpoints"][0].startswith(f"{proto}/{IPS[0]}:")
    sitl = tomllib.loads((tmp_path / "a" / "sitl.toml").read_text())["sitl"]
    assert [v["api_remote_host"] for v in sitl["vehicle"]] == [IPS[0]] * 2 + [IPS[1]] * 2

    m = merge_hosts(tmp_path / "merged", [tmp_path / "a", tmp_path / "b"], figures=False)
    sc = config.load(tmp_path / "merged" / "scenario.toml")
    assert hosts.hosts_of(sc)[1].agents == (2, 3)
    got = merge(sc, tmp_path / "merged")
    ref = sim.simulate(sc, wire_float32=True)
    assert np.isfinite(got.pose).all() and got.pose.shape == ref.pose.shape
    assert np.array_equal(got.pose, ref.pose), np.max(np.abs(got.pose - ref.pose))
    assert np.array_equal(got.d_hat, ref.d_hat)
    assert (tmp_path / "merged" / "trajectory.csv").exists() and m["steps"] == sc.steps
    assert all(a["missed_ticks"] == 0 for a in m["agents"].values()) and len(m["agents"]) == 4
    # premise: the followers moved, under wind, and agents 2, 3 heard 0, 1 across the veth
    assert np.abs(got.pose[-1, 0, 1:, :2] - got.pose[0, 0, 1:, :2]).max() > 0.2
    assert np.abs(got.d[:, 0, 1:]).max() > 1.0
    assert all(m["agents"][i]["transport"]["received"] > 0 for i in ("2", "3"))
