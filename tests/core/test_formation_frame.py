"""Formations in the leader's frame (``[formation] frame = "leader"``): the rotation, the slot
headings and the reference tree against hand computations, and the reference simulation
reaching consensus on a wedge that turns with a leader flying a circle (the paper's leader
command), with its premise: the world-fixed wedge does not turn."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from swarm_ctl import config, fleet, report, sim
from swarm_ctl.config import ConfigError
from swarm_ctl.config.parse import parse
from swarm_ctl.core.consensus import (
    leader_frame_poses,
    reference_heading,
    rotate_offsets,
    turn_heading_offsets,
)
from swarm_ctl.core.graph import Graph


def test_rotation_by_hand():
    d = np.array([[-3.0, 3.0], [-6.0, -6.0]])  # behind-left, behind-right of the leader
    assert rotate_offsets(d, np.zeros(2)).tolist() == d.tolist()  # heading east: as drawn
    # heading north (θ = π/2): forward is north, left is west
    np.testing.assert_allclose(rotate_offsets(d, np.full(2, math.pi / 2)),
                               [[-3.0, -3.0], [6.0, -6.0]], atol=1e-12)  # fmt: skip
    c, s = math.cos(0.3), math.sin(0.3)  # any heading: (c dx − s dy, s dx + c dy)
    np.testing.assert_allclose(rotate_offsets(d[:1], np.array([0.3])),
                               [[-3 * c - 3 * s, -3 * s + 3 * c]], rtol=1e-15)  # fmt: skip


def test_slot_headings_by_hand():
    """A slot 3 m behind and 3 m left of a leader turning left at 0.05 rad/s, 0.5 m/s: its
    velocity is 0.5 − 0.05·3 = 0.35 forward and 0.05·(−3) = −0.15 left, so it heads
    atan2(−0.15, 0.35) = −0.4049 rad off the leader; a straight leader: 0."""
    d = np.array([[-3.0, 3.0], [0.0, -6.0]])
    np.testing.assert_allclose(turn_heading_offsets(d, 0.5, 0.05),
                               [math.atan2(-0.15, 0.35), 0.0], rtol=1e-15)  # fmt: skip
    assert turn_heading_offsets(d, 0.5, 0.0).tolist() == [0.0, 0.0]


def test_reference_tree_and_the_leader_frame_poses_by_hand():
    # 1 ← leader and 2; 2 ← 1 and 3; 3 ← 1: each one's reference is the neighbour nearest the
    # leader (1: the leader; 2 and 3: follower 1)
    g = Graph.from_edges(3, [(1, 2, 1.0), (2, 1, 1.0), (2, 3, 1.0), (3, 1, 1.0)], [(1, 1.0)])
    idx, _, _ = g.neighbour_table()
    ref = g.reference_table()
    assert [int(idx[r][ref[r] == 1][0]) for r in range(3)] == [0, 1, 1]
    # follower 2 (δ = (−3, −3), φ = 0), its neighbours 1 (δ = (−3, 3)) heading π/2 and 3
    pose = np.array([[1.0, 2.0, 1.6]])
    nbr = np.array([[[4.0, 5.0, math.pi / 2], [0.0, 0.0, 0.0]]])
    off = np.array([[-3.0, -3.0]])
    nbr_off = np.array([[[-3.0, 3.0], [-6.0, 6.0]]])
    own, got, psi = leader_frame_poses(pose, off, np.zeros(1), nbr, nbr_off, np.zeros((1, 2)),
                                       np.array([[1.0, 0.0]]))  # fmt: skip
    assert psi.tolist() == pytest.approx([math.pi / 2])
    # R(π/2)(−3, −3) = (3, −3): own = (1 − 3, 2 + 3); neighbour 1: R(π/2)(−3, 3) = (−3, −3)
    np.testing.assert_allclose(own, [[-2.0, 5.0, 1.6]], atol=1e-12)
    np.testing.assert_allclose(got[0, 0], [7.0, 8.0, math.pi / 2], atol=1e-12)
    assert reference_heading(np.array([[0.1, 3.0]]), np.zeros((1, 2))).tolist() == [0.0]


def wedge_data(topology: str = "tree") -> dict:
    """The paper's scenario (its leader flies a circle: 0.5 m/s, 0.05 rad/s) with a 3-follower
    wedge on a tree graph (1 pinned; 2 and 3 receive from 1)."""
    with open(config.resolve("paper"), "rb") as fh:
        base = tomllib.load(fh)
    return fleet.generate(base, 3, topology=topology, seed=0, formation="wedge")


def wedge(frame: str, topology: str = "tree", seconds: float = 60.0):
    data = wedge_data(topology)
    data["formation"]["frame"] = frame
    data["timing"]["duration_s"] = seconds
    return parse(data)


def test_simulate_reaches_consensus_on_a_wedge_that_turns_with_the_leader():
    sc = wedge("leader")
    res = sim.simulate(sc)
    m = report.run_metrics(res)
    assert m["consensus"]["reached"] and m["consensus"]["at_s"] < 55.0, m["consensus"]
    pose = res.pose[:, 0]
    th0 = pose[-1, 0, 2]
    slots = pose[-1, 0, :2] + rotate_offsets(sc.formation.offset_array(3)[1:], np.full(3, th0))
    assert np.hypot(*(pose[-1, 1:, :2] - slots).T).max() < 0.1  # on the turned wedge
    assert th0 - pose[0, 0, 2] > 2.5  # premise: the leader turned (0.05 rad/s for 60 s)
    # the world frame's wedge keeps pointing east: its followers are metres off the turned slots
    ref = sim.simulate(wedge("world"))
    w = ref.pose[-1, 0]
    slots_w = w[0, :2] + rotate_offsets(sc.formation.offset_array(3)[1:], np.full(3, w[0, 2]))
    assert np.hypot(*(w[1:, :2] - slots_w).T).min() > 2.0


def test_frame_key():
    with pytest.raises(ConfigError, match=r"formation\.frame"):
        parse({**wedge_data(), "formation": {"frame": "body"}})


def test_follower_cycles_and_the_summary_warning():
    tree = parse(wedge_data("tree")).graph
    rand = parse(wedge_data("random")).graph  # seed 0: 1 ↔ 2, 1 ← 3, 2 ← 3
    assert not tree.follower_cycles() and rand.follower_cycles()
    sc = wedge("leader", topology="random", seconds=0.5)
    lines = report.summary_lines(report.run_metrics(sim.simulate(sc)))
    assert any("formation: wedge, in the leader's frame" in ln for ln in lines)
    assert any("cycles among followers" in ln for ln in lines)
