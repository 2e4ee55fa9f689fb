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
from system_testlib import FAST_SETUP, netns_available, veth_namespaces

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
    with veth_namespaces(NS, ("swhost_va", "swhost_vb"), IPS):
        yield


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
def test_two_host_swarm_equals_the_reference(two_hosts, tmp_path, port_offset, tls, capsys):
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

    if tls:
        m = merge_hosts(tmp_path / "merged", [tmp_path / "a", tmp_path / "b"], figures=False)
    else:  # the command line's merge step
        from swarm_ctl.cli import main

        argv = ["merge-hosts", str(tmp_path / "merged"), str(tmp_path / "a"), str(tmp_path / "b"),
                "--no-figures"]  # fmt: skip
        assert main(argv) == 0
        assert "steps from 2 hosts" in capsys.readouterr().out
        m = json.loads((tmp_path / "merged" / "metrics.json").read_text())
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


# ------------------------------------------------------------ the [[hosts]] tables (no netns)
def _split(**swarm) -> dict:
    _, data = scenario_data("paper", overrides={"swarm": {"zenoh_fabric": "router", **swarm}})
    data["hosts"] = [
        {"name": "a", "address": IPS[0], "agents": [0, 1], "sitl": True, "router": True},
        {"name": "b", "address": IPS[1], "agents": [2, 3]},
    ]
    return data


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (lambda d: d["hosts"][1].update(agents=[1, 2, 3]),
         r"hosts\.agents: every agent 0\.\.3 must run on exactly one host \(on two: \[1\]"),
        (lambda d: d["hosts"][1].update(agents=[2]), r"on none: \[3\]"),
        (lambda d: d["hosts"][1].update(sitl=True), r"hosts\.sitl: exactly one host"),
        (lambda d: d["hosts"][0].update(router=False), r"no host says router = true"),
        (lambda d: d["hosts"][1].update(address="hostb"),
         r"hosts\[1\]\.address = 'hostb': must be an IPv4 address"),
        (lambda d: d["hosts"][1].update(cpu=2), r"hosts\[1\]\.cpu: unknown key"),
        (lambda d: d["hosts"][1].update(name="a"), r"hosts: names \['a', 'a'\] must be unique"),
        (lambda d: d["hosts"][1].update(agents=[2, 9]), r"hosts\[1\]\.agents = \[2, 9\]"),
        (lambda d: d["swarm"].update(zenoh_fabric="mesh"),
         r"hosts with swarm\.zenoh_fabric = 'mesh'"),
        (lambda d: d["swarm"].update(zenoh_router="tcp/10.0.0.9:7447"),
         r"hosts\.router = true on 'a' and swarm\.zenoh_router"),
    ],
)  # fmt: skip
def test_bad_hosts_tables_name_the_field(mutate, pattern):
    d = _split()
    mutate(d)
    with pytest.raises(config.ConfigError, match=pattern):
        config.parse(d, "split.toml")


def test_host_share_ports_sitl_and_router(tmp_path):
    from swarm_ctl import fabric, ports
    from swarm_ctl.launch import sitl_config

    sc = config.parse(_split(), "split.toml")
    with pytest.raises(config.ConfigError, match="splits the swarm over hosts a, b: give --host"):
        hosts.share_of(sc, None)
    with pytest.raises(config.ConfigError, match=r"--host = 'c': not a host of split\.toml"):
        hosts.share_of(sc, "c")
    a, b = hosts.share_of(sc, "a"), hosts.share_of(sc, "b")
    sw = sc.swarm
    assert ports.needed_ports(sc, b) == [(f"agent {i} MAVLink", "udp", sw.api_port_base + i)
                                         for i in (2, 3)]  # fmt: skip
    assert ("the Zenoh router", "tcp", sw.zenoh_base_port) in ports.needed_ports(sc, a)
    assert fabric.router_endpoint(sc) == f"tcp/{IPS[0]}:{sw.zenoh_base_port}"
    assert fabric.launches_router(sc, a) and not fabric.launches_router(sc, b)
    assert json.loads(fabric.agent_config(sc, 3).get_json("connect/endpoints")) == [
        f"tcp/{IPS[0]}:{sw.zenoh_base_port}"
    ]
    t = sitl_config(sc, tmp_path, realtime=False)["sitl"]
    assert t["ports"]["host"] == IPS[0]
    assert [v["api_remote_host"] for v in t["vehicle"]] == [IPS[0]] * 2 + [IPS[1]] * 2
    assert hosts.agent_address(sc, 3) == IPS[1]
    # a one-host scenario is unchanged: everything on 127.0.0.1, no per-vehicle address
    one = config.parse(scenario_data("paper")[1], "paper.toml")
    t1 = sitl_config(one, tmp_path, realtime=False)["sitl"]
    assert t1["ports"]["host"] == "127.0.0.1" and "api_remote_host" not in t1["vehicle"][0]


def test_split_tls_needs_one_ca_for_every_host(tmp_path, port_offset):
    from swarm_ctl.launch import launch

    p = tmp_path / "split.toml"
    d = _split(zenoh_tls=True)
    p.write_text(config.dump_toml(d))
    with pytest.raises(
        config.ConfigError, match=r"zenoh_tls = true with \[\[hosts\]\]: every host"
    ):
        launch(p, tmp_path / "out", host="b", quiet=True, port_offset=port_offset)


def test_a_host_share_runs_only_where_its_address_is(tmp_path, port_offset):
    from swarm_ctl.launch import launch

    p = tmp_path / "split.toml"
    p.write_text(config.dump_toml(_split()))
    with pytest.raises(config.ConfigError, match=r"--host b: its address 10\.231\.9\.2 .* is not"):
        launch(p, tmp_path / "out", host="b", quiet=True, port_offset=port_offset)
