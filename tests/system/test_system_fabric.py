"""The star fabric: agents as clients of one Zenoh router that the launcher starts (plain and
with mutual TLS + ACL), flying the same run as the reference simulation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from system_testlib import FAST_SETUP

from swarm_ctl import config, sim
from swarm_ctl.launch import launch, merge

pytestmark = pytest.mark.timeout(180)


def run(tmp_path: Path, port_offset: int, swarm: dict, **kw) -> tuple[dict, config.Scenario]:
    over = config.merge(FAST_SETUP, {"swarm": swarm})
    m = launch("paper", tmp_path, port_offset=port_offset, overrides=over, figures=False,
               quiet=True, duration_s=1.0, **kw)  # fmt: skip
    assert not m["failed"], m
    return m, config.load(tmp_path / "scenario.toml")


@pytest.mark.parametrize(
    ("fabric", "tls"),
    [("router", True), ("mesh", False)],  # the default, router + tcp: test_system_launch.py
    ids=["router-mtls", "mesh-tcp"],
)
def test_fabric_lockstep_equals_the_reference(tmp_path, port_offset, fabric, tls):
    """Every agent a client of the launched router (one link each; over mTLS + the swarm ACL
    in the second case), or a peer of the mesh: the lock-step run equals
    ``simulate --wire-float32`` exactly."""
    m, sc = run(tmp_path, port_offset, {"zenoh_fabric": fabric, "zenoh_tls": tls})
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert got.pose.shape == ref.pose.shape and np.isfinite(got.pose).all()
    assert np.array_equal(got.pose, ref.pose), np.max(np.abs(got.pose - ref.pose))
    assert np.array_equal(got.d_hat, ref.d_hat)
    # premise: the swarm flew over the router (or the mesh, without one)
    if fabric == "router":
        router = json.loads((tmp_path / "router.json5").read_text().split("\n", 1)[1])
        ep = router["listen"]["endpoints"]
        assert ep == [f"{'tls' if tls else 'tcp'}/127.0.0.1:{sc.swarm.zenoh_base_port}"]
        assert ("access_control" in router) == tls
        assert m["exit_codes"]["router"] == 0
    else:
        assert "router" not in m["exit_codes"] and not (tmp_path / "router.json5").exists()
    assert all(a["missed_ticks"] == 0 and a["steps"] == sc.steps for a in m["agents"].values())
    assert np.abs(got.pose[-1, 0, 1:, :2] - got.pose[0, 0, 1:, :2]).max() > 0.2


def _sc(**swarm) -> config.Scenario:
    from swarm_ctl.launch import scenario_data

    return config.parse(scenario_data("paper", overrides={"swarm": swarm})[1], "paper.toml")


def test_fabric_errors_name_the_key_before_anything_starts(tmp_path):
    """What cannot work is a one-line ConfigError from ``fabric.check`` (run by launch before
    any process starts), never a silently plain session."""
    from swarm_ctl import fabric
    from transports.zenoh_security import make_local_pki

    with pytest.raises(config.ConfigError,
                       match=r"^paper\.toml: swarm\.zenoh_config = '/nope\.json5': No such file"):  # fmt: skip
        fabric.check(_sc(zenoh_fabric="mesh", zenoh_config="/nope.json5"))
    make_local_pki(tmp_path / "pki", "paper", range(4))
    client = str(Path(__file__).resolve().parents[2] / "configs" / "zenoh" / "client.json5")
    with pytest.raises(
        config.ConfigError, match=r"client\.json5': tcp/127\.0\.0\.1:7447: with TLS"
    ):
        fabric.check(_sc(zenoh_fabric="mesh", zenoh_config=client, zenoh_tls=True,
                         zenoh_tls_dir=str(tmp_path / "pki")))  # fmt: skip
    (tmp_path / "pki" / "router.key").unlink()
    with pytest.raises(config.ConfigError, match=r"swarm\.zenoh_tls_dir = .*router\.key not found"):
        fabric.check(_sc(zenoh_tls=True, zenoh_tls_dir=str(tmp_path / "pki")))
    # positive control: the same directory serves the mesh (no router certificate needed)
    fabric.check(_sc(zenoh_fabric="mesh", zenoh_tls=True, zenoh_tls_dir=str(tmp_path / "pki")))
    # --view needs the viewer's certificate too: a PKI made without it is refused up front
    from swarm_ctl.launch import check_view

    mesh = _sc(zenoh_fabric="mesh", zenoh_tls=True, zenoh_tls_dir=str(tmp_path / "pki"))
    check_view(mesh, 0)
    (tmp_path / "pki" / "viewer.crt").unlink()
    with pytest.raises(config.ConfigError, match=r"swarm\.zenoh_tls_dir = .*viewer\.crt not found"):
        check_view(mesh, 0)


def test_a_router_run_by_hand_with_tls_serves_the_launch(tmp_path, port_offset):
    """``python -m transports.router --tls-dir ...`` (a router the launcher does not start) and
    ``[swarm] zenoh_router = "tls/..."``: the launch flies through it over mutual TLS, equal
    to the reference; the launcher started no router of its own."""
    import os
    import subprocess
    import sys

    from transports.zenoh_security import make_local_pki

    make_local_pki(tmp_path / "pki", "paper", range(4))
    port = config.SwarmConfig().zenoh_base_port + port_offset + 50
    ep = f"tls/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    router = subprocess.Popen([sys.executable, "-m", "transports.router", "--tls-dir",
                               str(tmp_path / "pki"), "--swarm-id", "paper", "--agents", "4",
                               "--listen", ep], env=env, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert router.stdout.readline().endswith(" up\n")
        m, sc = run(tmp_path / "run", port_offset, {"zenoh_fabric": "router", "zenoh_router": ep,
                    "zenoh_tls": True, "zenoh_tls_dir": str(tmp_path / "pki")})  # fmt: skip
        got, ref = merge(sc, tmp_path / "run"), sim.simulate(sc, wire_float32=True)
        assert np.array_equal(got.pose, ref.pose)
        assert "router" not in m["exit_codes"] and not (tmp_path / "run" / "router.json5").exists()
    finally:
        router.terminate()
        router.wait(20)
