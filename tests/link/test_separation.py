"""The agent's separation layer (swarm_ctl/agent/separation.py) below the processes: its idle
test never skips a tick the QP would change, and where it skips, the command and the
controller state are what ``core.safety.apply`` gives."""

from __future__ import annotations

import numpy as np

from swarm_ctl import config
from swarm_ctl.agent.separation import Separation, watch_set
from swarm_ctl.agent.state import TickState
from swarm_ctl.config import controller_params
from swarm_ctl.core import controller, safety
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


def _output(u: np.ndarray, d: np.ndarray) -> controller.Output:
    n = u.shape[0]
    z = np.zeros((n, 3))
    return controller.Output(u_applied=u, u_nominal=u.copy(), e=z, d_hat=d, x_hat=z.copy(),
                             j_hat=np.zeros(n), wc_norm=np.zeros(n), wa_norm=np.zeros(n),
                             guard=np.zeros(n, bool))  # fmt: skip


def test_a_batch_whose_members_see_different_bands_gives_each_its_own_bits():
    """Followers 1 and 3 of a 6-follower wedge (three layers): 3 shares its layer with the
    leader and 6 (two others), 1 with 4 (one). Stepped as one batch (padded to two others)
    each gets the command and the observer state it gets alone, and the QP changed both."""
    sc = config.parse(scenario_data("paper", count=6)[1])
    params = controller_params(sc, wire_float32=True)
    around = Around()
    seps = {i: Separation(sc, i, around) for i in (1, 3)}  # type: ignore[arg-type]
    assert seps[1].others == [4] and seps[3].others == [0, 6]
    poses = {1: (0.0, 0.0, 0.0), 3: (10.0, 0.0, np.pi)}
    for j, (x, y) in {4: (1.3, 0.1), 0: (8.8, 0.2), 6: (10.2, 1.2)}.items():
        flags = int(Flags.LEADER if j == 0 else Flags.NONE)
        around.states[j] = Received(
            StateMsg(j, 100, 0.0, x, y, 0.0, 0.5, 0.0, 0.0, 0.0, flags), 0.0
        )

    def run(ids: list[int]):
        w = config.initial_weights(sc, np.array(ids), np.zeros(len(ids)))
        st = controller.init_state(np.array(ids), np.array([poses[i] for i in ids]), *w)
        u = np.array([[1.0, 0.1] if i == 1 else [1.0, -0.2] for i in ids])
        out = _output(u, np.full((len(ids), 2), 0.05))
        members = [TickState(s=None, n=100, k=10, pose=poses[i]) for i in ids]  # type: ignore[arg-type]
        st, out = Separation.filter([seps[i] for i in ids], members, st, out, params)
        return st, out, members

    st_b, out_b, mem_b = run([1, 3])
    for r, i in enumerate((1, 3)):
        st_1, out_1, mem_1 = run([i])
        assert np.array_equal(out_b.u_applied[r], out_1.u_applied[0])
        assert np.array_equal(st_b.obs.x_hat[r], st_1.obs.x_hat[0])
        assert mem_b[r].safety_code & 1 and mem_b[r].safety_du == mem_1[0].safety_du
