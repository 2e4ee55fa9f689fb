"""The launched swarm in the SITL's multicopter frame: SITL + one process per agent over
MAVLink/UDP and Zenoh, against the reference simulation of the same plant
(swarm_common.multicopter), and the lag-aware controller of docs/multicopter.md reaching
consensus where the paper's controller flies away."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from system_testlib import FAST_SETUP

from swarm_ctl import config, report, sim
from swarm_ctl.launch import launch, merge

pytestmark = pytest.mark.timeout(240)


def run(tmp_path: Path, port_offset: int, cfg: str, **kw) -> tuple[dict, config.Scenario]:
    over = config.merge(FAST_SETUP, kw.pop("overrides", {}))
    m = launch(cfg, tmp_path, port_offset=port_offset, overrides=over, figures=False,
               quiet=True, **kw)  # fmt: skip
    assert not m["failed"], m
    return m, config.load(tmp_path / "scenario.toml")


def test_multicopter_lockstep_launch_equals_the_reference_simulation(tmp_path, port_offset):
    """The paper's controller in the multicopter frame (lag 0.3 s, paper wind as air
    velocity): the MAVLink + Zenoh run is the reference's to 1e-6 over its first 1.5 s,
    and the lock-step line names that reference and its frame."""
    over = {"vehicle": {"frame": "multicopter"}}
    m, sc = run(tmp_path, port_offset, "paper", duration_s=1.5, overrides=over,
                personality="px4")  # fmt: skip
    assert m["lockstep"]["deterministic"], m["lockstep"]
    assert report.lockstep_line(m).endswith("(the run simulate --wire-float32 computes, "
                                            "multicopter frame)")  # fmt: skip
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert got.pose.shape == ref.pose.shape and np.isfinite(got.pose).all()
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert np.max(np.abs(got.d_hat - ref.d_hat)) <= 1e-6
    assert np.max(np.abs(got.d - ref.d)) <= 1e-6  # the air velocity the SITL blew
    # premise: the vehicles moved, under a wind, and the lag was there (the leader, from
    # rest, covers less than u0 · t)
    assert np.abs(got.pose[-1, 0, 1:, :2] - got.pose[0, 0, 1:, :2]).max() > 0.3
    assert np.abs(got.d[:, 0, 1:]).max() > 1.0
    lead = np.linalg.norm(got.pose[-1, 0, 0, :2] - got.pose[0, 0, 0, :2])
    assert 0.5 * 0.5 * 1.5 < lead < 0.9 * 0.5 * 1.5
