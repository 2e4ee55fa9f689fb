"""An agent's in-neighbours' newest states as this tick's controller inputs (floats)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from swarm_ctl.agent.state import Command, Pose
from transports import Flags, StateMsg, Transport

_NO_CONTROL = int(Flags.NO_CONTROL)


class NeighbourInputs:
    """In-neighbours (id, weight a_ij, formation offset δ_j in m) read from ``transport``:
    in lock-step waited for (``wait_s``, wall seconds, each wait's length appended to
    ``waits``), in real time the newest taken. A state ``age_limit_ticks`` or more old (or as
    far ahead), or from a vehicle out of velocity control, is missing."""

    def __init__(
        self,
        table: Sequence[tuple[int, float, tuple[float, ...]]],
        transport: Transport,
        *,
        dt_s: float,
        age_limit_ticks: int,
        wait_s: float,
        realtime: bool,
        clock: Callable[[], float],
        waits: list[float],
    ) -> None:
        self.table = list(table)
        self.tr = transport
        self.dt_s = dt_s
        self.age_limit_ticks = age_limit_ticks
        self.wait_s = wait_s
        self.realtime = realtime
        self.clock = clock
        self.waits = waits
        # [formation] frame = "leader" (``turn``): (the reference neighbour's id, the slot
        # headings φ by agent id); None: the world-fixed offsets above
        self.turn: tuple[int, Sequence[float]] | None = None

    def inputs(
        self, pose: Pose, n: int
    ) -> tuple[list[Pose], list[Command], list[float], int, float, str]:
        """At SITL tick ``n``: each in-neighbour's formation-frame pose X_j − δ_j, last
        nominal command and weight; a missing one weight 0 at the agent's own formation-frame
        ``pose`` (a harmless placeholder).

        Also returns the number missing, the largest age used and every in-neighbour's age
        ("j:age_s" joined by ";", age = own tick time − the neighbour's tick time, "j:-" if
        never heard from)."""
        return self._assemble(pose, n, self._received(n), None)

    def inputs_turned(
        self, world: Pose, offset: tuple[float, float], phi: float, n: int
    ) -> tuple[Pose, tuple[float, float], list[Pose], list[Command], list[float], int, float, str]:
        """``frame = "leader"`` (consensus.leader_frame_poses, in floats): ψ = the reference
        neighbour's θ − φ (its state of this tick; missing: this agent's own θ − φ), then this
        agent's formation-frame pose X − R(ψ) δ, θ − φ from its ``world`` pose, its turned
        offset R(ψ) δ (m), and ``inputs``'s lists with each neighbour's X_j − R(ψ) δ_j,
        θ_j − φ_j."""
        assert self.turn is not None
        ref, phis = self.turn
        got = self._received(n)
        m = got.get(ref)
        usable = m is not None and self._usable(m, n)
        psi = m.theta_rad - phis[ref] if usable and m is not None else world[2] - phi
        c, s = math.cos(psi), math.sin(psi)
        dx, dy = offset
        rx, ry = c * dx - s * dy, s * dx + c * dy
        own = (world[0] - rx, world[1] - ry, world[2] - phi)
        return (own, (rx, ry), *self._assemble(own, n, got, (c, s, phis)))

    def _received(self, n: int) -> dict[int, StateMsg]:
        if self.realtime:
            return {j: r.msg for j, r in self.tr.latest().items()}
        t0 = self.clock()
        got = self.tr.wait_for_tick(n, self.wait_s)
        self.waits.append(self.clock() - t0)
        return got

    def _usable(self, m: StateMsg, n: int) -> bool:
        limit = self.age_limit_ticks
        return not (n - m.tick >= limit or m.tick > n + limit or m.flags & _NO_CONTROL)

    def _assemble(
        self, pose: Pose, n: int, got: dict[int, StateMsg], turned
    ) -> tuple[list[Pose], list[Command], list[float], int, float, str]:
        dt, limit = self.dt_s, self.age_limit_ticks
        nbr_pose: list[Pose] = []
        nbr_u: list[Command] = []
        w: list[float] = []
        missing, max_age = 0, 0.0
        ages = []
        for j, a, (djx, djy) in self.table:
            m = got.get(j)
            ages.append(f"{j}:-" if m is None else f"{j}:{(n - m.tick) * dt:.3f}")
            if (
                m is None or n - m.tick >= limit or m.tick > n + limit or m.flags & _NO_CONTROL
            ):  # a vehicle in its autopilot's mode: not consensus
                missing += 1
                if m is not None:
                    max_age = max(max_age, (n - m.tick) * dt)
                nbr_pose.append(pose)  # harmless placeholder, weight 0
                nbr_u.append((0.0, 0.0))
                w.append(0.0)
                continue
            max_age = max(max_age, (n - m.tick) * dt)
            if turned is None:
                nbr_pose.append((m.x_m - djx, m.y_m - djy, m.theta_rad))
            else:  # δ_j turned by this agent's ψ, θ_j less its slot heading
                c, s, phis = turned
                nbr_pose.append((m.x_m - (c * djx - s * djy), m.y_m - (s * djx + c * djy),
                                 m.theta_rad - phis[j]))  # fmt: skip
            nbr_u.append((m.v_nominal_m_s, m.w_nominal_rad_s))
            w.append(a)
        return nbr_pose, nbr_u, w, missing, max_age, ";".join(ages)
