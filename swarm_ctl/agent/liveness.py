"""Which agents of the swarm have gone, and whether one agent still has a path to the leader
through the live ones (liveliness from the transport, the graph from the scenario)."""

from __future__ import annotations

import logging

from swarm_ctl.core.graph import Graph
from transports import Transport


class Liveness:
    """Agent ``agent_id``'s view of who is gone (seen alive, then lost)."""

    def __init__(self, agent_id: int, graph: Graph, transport: Transport, log: logging.Logger):
        self.agent_id = agent_id
        self.graph = graph
        self.tr = transport
        self.log = log
        self.cut_off = False  # no path to the leader left
        self._seen_alive: set[int] = set()
        self._dead: frozenset[int] = frozenset()
        self._version: int | None = None

    def update(self, k: int) -> bool:
        """Brought up to date at tick ``k`` (said with the tick: a log read later cannot tell
        it otherwise); returns ``cut_off``. Cheap when nothing changed (the transport's
        ``liveness_version``)."""
        version = self.tr.liveness_version
        if version == self._version:
            return self.cut_off
        self._version = version
        alive = self.tr.alive_agents()
        self._seen_alive |= alive
        dead = frozenset(self._seen_alive - alive - {self.agent_id})
        if dead == self._dead:
            return self.cut_off
        self._dead = dead
        me = self.agent_id
        cut = me > 0 and me in self.graph.unreachable(removed=dead)
        gone = sorted(dead)
        if cut and not self.cut_off:
            self.log.warning(
                f"agent {me}: no path to the leader at k = {k} (gone: {gone}); holding"
            )
        elif self.cut_off and not cut:
            self.log.info(f"agent {me}: path to the leader restored at k = {k} (gone: {gone})")
        elif gone:
            self.log.info(
                f"agent {me}: agents {gone} gone at k = {k}; a path to the leader remains"
            )
        self.cut_off = cut
        return cut
