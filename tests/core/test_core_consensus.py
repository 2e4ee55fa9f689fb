"""Consensus error (7) with wrapped angles, against hand computation and invariances."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_ctl.core.consensus import consensus_error, stage_cost
from swarm_ctl.core.graph import Graph


def test_three_node_graph_by_hand():
    # leader 0 and followers 1, 2: a10 = 1, a12 = 2, a21 = 0.5
    g = Graph.from_edges(2, [(1, 2, 2.0), (2, 1, 0.5)], [(1, 1.0)])
    x0 = (0.0, 0.0, 3.0)
    x1 = (1.0, 2.0, -3.0)
    x2 = (-1.0, 0.5, 0.5)
    poses = np.array([x0, x1, x2])
    idx, w, _ = g.neighbour_table()
    e = consensus_error(poses[1:], poses[idx], w)
    # follower 1: 1·(X1 − X0) + 2·(X2 diff): θ diffs wrapped: −3 − 3 = −6 -> −6 + 2π
    th10 = -6.0 + 2 * math.pi
    th12 = -3.5  # -> −3.5 + 2π
    e1 = [1 * (1 - 0) + 2 * (1 - -1), 1 * (2 - 0) + 2 * (2 - 0.5), th10 + 2 * (th12 + 2 * math.pi)]
    e2 = [0.5 * (-1 - 1), 0.5 * (0.5 - 2), 0.5 * (0.5 - -3.0 - 2 * math.pi)]  # 3.5 wraps
    np.testing.assert_allclose(e, [e1, e2], atol=1e-12)


angles = st.floats(-20, 20, allow_nan=False)
coords = st.floats(-100, 100, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(coords, coords, angles), min_size=4, max_size=4),
    coords,
    coords,
    st.integers(-3, 3),
)
def test_invariant_to_common_translation_and_2pi_turns(poses, dx, dy, turns):
    g = Graph.from_edges(3, [(1, 2, 1.0), (2, 3, 0.5), (3, 1, 2.0)], [(1, 1.0), (3, 0.5)])
    idx, w, _ = g.neighbour_table()
    p = np.array(poses)
    e = consensus_error(p[1:], p[idx], w)
    q = p.copy()
    q[:, 0] += dx
    q[:, 1] += dy
    q[2, 2] += 2 * math.pi * turns
    e2 = consensus_error(q[1:], q[idx], w)
    np.testing.assert_allclose(e2[:, :2], e[:, :2], atol=1e-9)
    np.testing.assert_allclose(e2[:, 2], e[:, 2], atol=1e-9)
    assert np.all(np.abs(e[:, 2]) <= math.pi * w.sum(axis=1) + 1e-12)


def test_stage_cost_by_hand():
    e = np.array([[1.0, 2.0, 0.5]])
    u = np.array([[0.3, -0.2]])
    nbr_u = np.array([[[1.0, 1.0], [2.0, 0.0]]])
    mask = np.array([[True, False]])  # the second neighbour is the leader: not charged
    s = np.diag([1.0, 2.0, 3.0])
    r = np.diag([1.0, 4.0])
    rij = np.diag([0.5, 0.5])
    c = stage_cost(e, u, nbr_u, mask, s, r, rij)
    want = 1 + 2 * 4 + 3 * 0.25 + 0.09 + 4 * 0.04 + 0.5 * (1 + 1)
    np.testing.assert_allclose(c, [want], rtol=1e-14)
