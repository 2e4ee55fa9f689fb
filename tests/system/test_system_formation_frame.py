"""Formations in the leader's frame, launched: a 3-follower wedge on a tree graph with
``[formation] frame = "leader"`` flown by real processes (lock-step, MAVLink over UDP, Zenoh)
equals the reference simulation with the float32 wire model, as the world-fixed formation
does (docs/launch.md); premise: the turned offsets changed the flight (the world frame's run
differs)."""

from __future__ import annotations

import numpy as np
import pytest
from system_testlib import FAST_SETUP

from swarm_ctl import config, sim
from swarm_ctl.launch import launch, merge

pytestmark = pytest.mark.timeout(180)


def test_leader_frame_wedge_launch_equals_simulate(tmp_path, port_offset):
    # three altitude layers climb to 6 m: a later common start than FAST_SETUP's
    over = config.merge(FAST_SETUP, {"formation": {"frame": "leader"}, "swarm": {"start_s": 7.0}})
    m = launch("paper", tmp_path, port_offset=port_offset, overrides=over, duration_s=1.5,
               count=3, topology="tree", formation="wedge", figures=False,
               quiet=True)  # fmt: skip
    assert not m["failed"], m
    assert m["lockstep"]["deterministic"], m["lockstep"]
    sc = config.load(tmp_path / "scenario.toml")
    assert sc.formation.frame == "leader" and sc.n == 3
    got = merge(sc, tmp_path)
    ref32 = sim.simulate(sc, wire_float32=True)
    assert got.pose.shape == ref32.pose.shape and np.isfinite(got.pose).all()
    assert np.max(np.abs(got.pose - ref32.pose)) <= 1e-6
    assert np.max(np.abs(got.d_hat - ref32.d_hat)) <= 1e-6
    data = config.read_toml(tmp_path / "scenario.toml")
    data["formation"]["frame"] = "world"
    world = sim.simulate(config.parse(data), wire_float32=True)
    assert np.max(np.abs(world.pose - ref32.pose)) > 1e-3  # premise: the turn mattered
