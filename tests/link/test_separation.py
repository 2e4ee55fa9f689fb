"""The agent's separation layer (swarm_ctl/agent/separation.py) below the processes: its idle
test never skips a tick the QP would change, and where it skips, the command and the
controller state are what ``core.safety.apply`` gives."""

from __future__ import annotations

import numpy as np

from swarm_ctl import config
from swarm_ctl.agent.separation import Separation, watch_set
from swarm_ctl.agent.state import TickState
from swarm_ctl.config import controller_params
from swarm_ctl.core import safety
from swarm_ctl.launch import scenario_data
from transports import Flags, StateMsg
from transports.base import Received


class Around:
    """A transport's ``surroundings`` and nothing else."""

    def __init__(self) -> None:
        self.states: dict[int, Received] = {}

    def surroundings(self) -> dict[int, Received]:
        return self.states


def _scene(rng, sep: Separation, around: Around, n: int, spread: float) -> None:
    around.states = {}
    for j in sep.others:
        x, y = rng.uniform(-spread, spread, 2)
        msg = StateMsg(j, n - int(rng.integers(0, 3)), 0.0, float(x), float(y),
                       float(rng.uniform(-3, 3)), float(rng.uniform(-1, 1)),
                       float(rng.uniform(-1, 1)), 0.0, 0.0,
                       int(Flags.LEADER if j == 0 else Flags.NONE))  # fmt: skip
        around.states[j] = Received(msg, 0.0)


def test_only_vehicles_within_r_in_altitude_are_watched_and_constrain():
    """A --count wedge flies in three layers 2 m apart and R = 1.5 m: follower 2 is constrained
    only by its own layer's vehicle 5; with one layer (no formation) by every other."""
    sc = config.parse(scenario_data("paper", count=5)[1])
    sep = Separation(sc, 2, Around())  # type: ignore[arg-type]  # only surroundings() is used
    nbrs = {j for j, _ in sc.graph.in_neighbours(2)}
    assert sep.others == [5]
    assert watch_set(sc, 2) == frozenset({5}) - nbrs
    assert watch_set(sc, 0) == frozenset()  # the leader does not run the layer
    flat = config.parse(scenario_data("paper", count=5, formation="none")[1])
    assert Separation(flat, 2, Around()).others == [0, 1, 3, 4, 5]  # type: ignore[arg-type]


def test_the_idle_test_skips_only_ticks_the_qp_leaves_unchanged_and_gives_its_bits():
    sc = config.parse(scenario_data("paper", count=5, formation="none")[1])
    assert sc.safety.enabled
    params = controller_params(sc, wire_float32=True)
    around = Around()
    sep = Separation(sc, 2, around)  # type: ignore[arg-type]  # only surroundings() is used
    skipped, changed, missed = _run(sc, sep, around, params)
    assert not missed, missed[:3]
    assert skipped > 300 and changed > 100, (skipped, changed)  # premise: both kinds of tick


def test_negative_control_a_test_fifty_times_too_bold_skips_ticks_the_qp_changes():
    sc = config.parse(scenario_data("paper", count=5, formation="none")[1])
    params = controller_params(sc, wire_float32=True)
    around = Around()
    sep = Separation(sc, 2, around)  # type: ignore[arg-type]
    sep._gamma *= 50.0  # the bound's right-hand side 50x too large
    _, _, missed = _run(sc, sep, around, params)
    assert missed


def _run(sc, sep: Separation, around: Around, params) -> tuple[int, int, list[int]]:
    """1500 random scenes: (ticks skipped, ticks the QP changed, skipped ticks it changed)."""
    rng = np.random.default_rng(7)
    skipped, changed, missed = 0, 0, []
    for trial in range(1500):
        n = 1000 + trial
        _scene(rng, sep, around, n, spread=float(rng.choice([2.0, 6.0, 30.0])))
        ts = TickState(s=None, n=n, k=trial, pose=(0.0, 0.0, float(rng.uniform(-3, 3))))  # type: ignore[arg-type]
        u = rng.uniform(-2, 2, 2)
        d = rng.uniform(-0.5, 0.5, 2)
        quiet = sep._quiet(ts, u.tolist(), d.tolist())
        pose, q, coop, valid = sep._view(n)
        full = safety.filter_commands(
            np.array([ts.pose]), u[None], d[None], pose, q, coop, valid, sep.dz, sep.params,
            sc.dt_s, params.u_max, sep.model,
        )  # fmt: skip
        changed += bool(full.active[0])
        if quiet:
            skipped += 1
            if full.active[0] or full.infeasible[0] or not (full.u[0] == u).all():
                missed.append(trial)
    return skipped, changed, missed
