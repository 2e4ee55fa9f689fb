"""Directed communication graph with a pinned leader (paper §2, §3; docs/paper.md §1).

Agents are numbered 0 (leader) and 1..n (followers). a_ij > 0 iff follower i receives from
follower j (j ≠ i); a_i0 > 0 iff follower i receives the leader ("pinning"). Information
flows j → i, so consensus needs every follower to be reachable from the leader along those
edges (a spanning tree rooted at the leader). d_i = Σ_j a_ij, L = D − A.

For batching, each follower's in-neighbours (the leader included, with weight a_i0) are laid
out in a padded table ``nbr_index (n, K)`` of agent ids with weights ``nbr_weight (n, K)``
(padding: agent 0 with weight 0, harmless in every weighted sum).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import cast

import numpy as np


class GraphError(ValueError):
    """An invalid communication graph; the message names the offending followers or edges."""


@dataclass(frozen=True)
class Graph:
    """Follower adjacency ``adjacency[i-1, j-1] = a_ij`` and pinning ``pins[i-1] = a_i0``."""

    adjacency: np.ndarray
    pins: np.ndarray

    @classmethod
    def from_edges(
        cls,
        n: int,
        edges: Iterable[tuple[int, int, float]],
        pins: Iterable[tuple[int, float]],
    ) -> Graph:
        """Build and validate from (i, j, a_ij) "i receives from j" edges and (i, a_i0) pins.

        Follower ids are 1..n. Raises GraphError on self loops, unknown ids, negative or
        non-finite weights, duplicates, or followers that cannot reach the leader.
        """
        if n < 1:
            raise GraphError(f"a swarm needs at least one follower, got n={n}")
        a = np.zeros((n, n))
        p = np.zeros(n)
        seen: set[tuple[int, int]] = set()
        for i, j, w in edges:
            for who in (i, j):
                if not (1 <= who <= n):
                    raise GraphError(f"edge ({i}, {j}): follower id {who} not in 1..{n}")
            if i == j:
                raise GraphError(f"edge ({i}, {j}): self loop (a_ii must be 0)")
            if (i, j) in seen:
                raise GraphError(f"edge ({i}, {j}) given twice")
            seen.add((i, j))
            a[i - 1, j - 1] = w
        pinned: set[int] = set()
        for i, w in pins:
            if not (1 <= i <= n):
                raise GraphError(f"pin ({i}): follower id {i} not in 1..{n}")
            if i in pinned:
                raise GraphError(f"pin ({i}) given twice")
            pinned.add(i)
            p[i - 1] = w
        g = cls(adjacency=a, pins=p)
        g.validate()
        return g

    @property
    def n(self) -> int:
        """Number of followers."""
        return self.pins.shape[0]

    def validate(self) -> None:
        """Check weights and that every follower is reachable from the leader."""
        a, p = self.adjacency, self.pins
        if a.shape != (self.n, self.n):
            raise GraphError(f"adjacency must be {self.n}x{self.n}, got {a.shape}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(p))):
            raise GraphError("weights must be finite")
        bad = [(i + 1, j + 1) for i, j in zip(*np.nonzero(a < 0), strict=True)]
        bad += [(i + 1, 0) for i in np.nonzero(p < 0)[0]]
        if bad:
            raise GraphError(f"weights must be >= 0; negative at (i, j) = {bad}")
        loops = [i + 1 for i in range(self.n) if a[i, i] != 0]
        if loops:
            raise GraphError(f"self loops at followers {loops} (a_ii must be 0)")
        unreachable = self.unreachable()
        if unreachable:
            raise GraphError(
                "no spanning tree rooted at the leader: followers "
                f"{unreachable} cannot be reached from the leader (agent 0)"
            )

    def unreachable(self, removed: Iterable[int] = ()) -> list[int]:
        """Followers (ids) with no directed path from the leader, with ``removed`` ids cut out."""
        gone = set(removed)
        # numpy ids first, then the int ones the walk adds
        reached = cast(
            "set[int | np.integer]", {i + 1 for i in np.nonzero(self.pins > 0)[0]} - gone
        )
        frontier = list(reached)
        while frontier:
            j = frontier.pop()
            for i in np.nonzero(self.adjacency[:, j - 1] > 0)[0]:
                fid = int(i) + 1
                if fid not in reached and fid not in gone:
                    reached.add(fid)
                    frontier.append(fid)
        return [i for i in range(1, self.n + 1) if i not in reached and i not in gone]

    @cached_property
    def degree(self) -> np.ndarray:
        """d_i = Σ_j a_ij (followers only), shape (n,)."""
        return self.adjacency.sum(axis=1)

    @cached_property
    def laplacian(self) -> np.ndarray:
        """L = D − A, shape (n, n)."""
        return np.diag(self.degree) - self.adjacency

    @cached_property
    def gain(self) -> np.ndarray:
        """d_i + a_i0, the factor of ∂e_i(k+1)/∂u_i(k) in (33), shape (n,)."""
        return self.degree + self.pins

    def in_neighbours(self, i: int) -> list[tuple[int, float]]:
        """[(agent id, weight)] that follower i receives from; the leader is id 0."""
        out = [(0, float(self.pins[i - 1]))] if self.pins[i - 1] > 0 else []
        out += [
            (int(j) + 1, float(self.adjacency[i - 1, j]))
            for j in np.nonzero(self.adjacency[i - 1])[0]
        ]
        return out

    def out_neighbours(self, agent: int) -> list[int]:
        """Followers that receive from ``agent`` (0 = leader)."""
        col = self.pins if agent == 0 else self.adjacency[:, agent - 1]
        return [int(i) + 1 for i in np.nonzero(col > 0)[0]]

    @cached_property
    def max_in_degree(self) -> int:
        """K: the largest number of in-neighbours (leader included) of any follower."""
        return max(len(self.in_neighbours(i)) for i in range(1, self.n + 1))

    def neighbour_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Padded in-neighbour table: (index (n, K) int, weight (n, K), is_follower (n, K) bool).

        index holds agent ids (0 = leader); padding entries are (0, 0.0, False).
        """
        k = self.max_in_degree
        idx = np.zeros((self.n, k), dtype=np.intp)
        w = np.zeros((self.n, k))
        fol = np.zeros((self.n, k), dtype=bool)
        for i in range(1, self.n + 1):
            for slot, (j, wij) in enumerate(self.in_neighbours(i)):
                idx[i - 1, slot] = j
                w[i - 1, slot] = wij
                fol[i - 1, slot] = j != 0
        return idx, w, fol

    def reference_table(self) -> np.ndarray:
        """(n, K) one-hot over ``neighbour_table``'s slots: each follower's in-neighbour
        closest to the leader in hops (the leader itself if pinned; ties: the first slot).
        These edges form a spanning tree toward the leader, so what is relayed along them
        (the leader's heading of ``[formation] frame = "leader"``) has no loop."""
        idx, w, _ = self.neighbour_table()
        hops = {0: 0}
        while len(hops) < self.n + 1:
            grown = False
            for i in range(1, self.n + 1):
                near = [hops[j] for j, wij in self.in_neighbours(i) if wij > 0 and j in hops]
                if i not in hops and near:
                    hops[i] = 1 + min(near)
                    grown = True
            if not grown:
                break  # validate() refuses a follower without a path to the leader
        ref = np.zeros_like(w)
        for r in range(self.n):
            slots = [(hops.get(int(idx[r, s]), 10**9), s) for s in range(w.shape[1]) if w[r, s] > 0]
            if slots:
                ref[r, min(slots)[1]] = 1.0
        return ref

    def follower_cycles(self) -> bool:
        """Whether the followers' edges (j → i, i and j followers) hold a directed cycle."""
        state = dict.fromkeys(range(1, self.n + 1), 0)  # 0 new, 1 on the path, 2 done

        def visit(i: int) -> bool:
            state[i] = 1
            for j, wij in self.in_neighbours(i):
                if j == 0 or wij <= 0:
                    continue
                if state[j] == 1 or (state[j] == 0 and visit(j)):
                    return True
            state[i] = 2
            return False

        return any(state[i] == 0 and visit(i) for i in range(1, self.n + 1))
