"""Graph validation, degrees, Laplacian and neighbour tables (paper §2, docs/paper.md §1)."""

import numpy as np
import pytest

from swarm_ctl.core.graph import Graph, GraphError

PAPER_EDGES = [(1, 2, 1.0), (2, 3, 1.0), (3, 1, 1.0)]


def paper_graph() -> Graph:
    return Graph.from_edges(3, PAPER_EDGES, [(1, 1.0)])


def test_paper_graph_degree_laplacian_and_neighbours():
    g = paper_graph()
    np.testing.assert_array_equal(g.degree, [1, 1, 1])
    np.testing.assert_array_equal(g.gain, [2, 1, 1])
    np.testing.assert_array_equal(g.laplacian, [[1, -1, 0], [0, 1, -1], [-1, 0, 1]])
    assert g.in_neighbours(1) == [(0, 1.0), (2, 1.0)]
    assert g.in_neighbours(2) == [(3, 1.0)]
    assert g.out_neighbours(0) == [1]
    assert g.out_neighbours(1) == [3]
    idx, w, fol = g.neighbour_table()
    np.testing.assert_array_equal(idx, [[0, 2], [3, 0], [1, 0]])
    np.testing.assert_array_equal(w, [[1, 1], [1, 0], [1, 0]])
    np.testing.assert_array_equal(fol, [[False, True], [True, False], [True, False]])


def test_unreachable_followers_are_named():
    # 3 receives only from 2 and 2 only from 3: neither can reach the leader.
    with pytest.raises(GraphError, match=r"followers \[2, 3\] cannot be reached"):
        Graph.from_edges(3, [(2, 3, 1.0), (3, 2, 1.0)], [(1, 1.0)])


def test_no_pin_at_all():
    with pytest.raises(GraphError, match=r"followers \[1, 2\]"):
        Graph.from_edges(2, [(1, 2, 1.0), (2, 1, 1.0)], [])


@pytest.mark.parametrize(
    ("edges", "pins", "msg"),
    [
        ([(1, 1, 1.0)], [(1, 1.0)], "self loop"),
        ([(1, 2, -1.0), (2, 1, 1.0)], [(1, 1.0)], "negative"),
        ([(2, 1, 1.0)], [(1, -1.0)], "negative"),
        ([(1, 4, 1.0)], [(1, 1.0)], "not in 1..2"),
        ([(2, 1, 1.0), (2, 1, 2.0)], [(1, 1.0)], "given twice"),
        ([(2, 1, 1.0)], [(1, 1.0), (1, 2.0)], "given twice"),
        ([(2, 1, float("inf"))], [(1, 1.0)], "finite"),
    ],
)
def test_invalid_graphs(edges, pins, msg):
    with pytest.raises(GraphError, match=msg):
        Graph.from_edges(2, edges, pins)


def test_unreachable_after_removal():
    # two paths to 3 (via 1 and via 2): removing 1 leaves 3 connected; removing both does not
    g = Graph.from_edges(3, [(3, 1, 1.0), (3, 2, 1.0)], [(1, 1.0), (2, 1.0)])
    assert g.unreachable(removed=[1]) == []
    assert g.unreachable(removed=[1, 2]) == [3]
