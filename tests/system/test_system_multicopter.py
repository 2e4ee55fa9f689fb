"""The launched swarm in the SITL's multicopter frame: SITL + one process per agent over
MAVLink/UDP and Zenoh, against the reference simulation of the same plant
(swarm_common.multicopter), and the lag-aware controller of docs/multicopter.md reaching
consensus where the paper's controller flies away."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from system_testlib import FAST_SETUP

from swarm_ctl import config, report, sim
from swarm_ctl.launch import launch, merge

pytestmark = pytest.mark.timeout(600)


def run(tmp_path: Path, port_offset: int, cfg: str, **kw) -> tuple[dict, config.Scenario]:
    over = config.merge(FAST_SETUP, kw.pop("overrides", {}))
    m = launch(cfg, tmp_path, port_offset=port_offset, overrides=over, figures=False,
               quiet=True, **kw)  # fmt: skip
    assert not m["failed"], m
    return m, config.load(tmp_path / "scenario.toml")


def test_multicopter_lockstep_launch_equals_the_reference_and_reaches_consensus(
    tmp_path, port_offset
):
    """configs/paper-multicopter.toml (0.3 s velocity lag, the paper's wind as air velocity,
    the lag-aware observer with its lateral command), PX4, 8 s: the MAVLink + Zenoh run is
    the reference's to 1e-6 and the lock-step line names that reference and its frame; the
    reference flown on to 30 s reaches consensus with no guard reset; the paper's controller
    on the same vehicles is tens of metres off after 12 s (the reference, equal to its
    launch: the negative control)."""
    m, sc = run(tmp_path, port_offset, "paper-multicopter", duration_s=8.0, personality="px4")
    assert m["lockstep"]["deterministic"], m["lockstep"]
    assert report.lockstep_line(m).endswith("(the run simulate --wire-float32 computes, "
                                            "multicopter frame)")  # fmt: skip
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert got.pose.shape == ref.pose.shape and np.isfinite(got.pose).all()
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert np.max(np.abs(got.d_hat - ref.d_hat)) <= 1e-6
    assert np.max(np.abs(got.d - ref.d)) <= 1e-6  # the air velocity the SITL blew
    assert sum(m["guard_resets"]) == 0 and m["flew_away_at_s"] is None
    on = report.run_metrics(sim.simulate(replace(sc, duration_s=30.0), wire_float32=True))
    assert on["consensus"]["reached"], report.verdict_line(on)
    assert sum(on["guard_resets"]) == 0
    # premise: a wind, and a lag (the leader, from rest, covers less than u0 t in its
    # first second)
    assert np.abs(got.d[:, 0, 1:]).max() > 1.0
    lead = np.linalg.norm(got.pose[200, 0, 0, :2] - got.pose[0, 0, 0, :2])
    assert 0.3 * 0.5 * 1.0 < lead < 0.8 * 0.5 * 1.0
    naive = config.load(tmp_path / "scenario.toml",
                        {"observer": {"model_lag_s": 0.0, "alpha": 1.5, "zeta": 100.0}})  # fmt: skip
    bad = report.run_metrics(sim.simulate(naive, steps=round(12.0 / sc.dt_s)))
    assert bad["consensus"]["worst_pos_m"] > 10.0  # (tens of metres, and growing)
