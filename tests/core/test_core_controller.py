"""controller.step: batch parity, closed-loop behaviour and its negative control."""

from dataclasses import replace

import numpy as np
import pytest

from swarm_ctl import config, report, sim
from swarm_ctl.core import controller


def random_inputs(rng, n, k):
    return controller.Inputs(
        pose=rng.normal(size=(n, 3)),
        nbr_pose=rng.normal(size=(n, k, 3)),
        nbr_u=rng.normal(size=(n, k, 2)),
        nbr_weight=rng.uniform(0, 2, size=(n, k)),
        nbr_follower=rng.uniform(size=(n, k)) > 0.3,
    )


def take(inp, i):
    def one(x):
        return None if x is None else x[i : i + 1]

    return controller.Inputs(*(one(getattr(inp, f)) for f in inp.__dataclass_fields__))


@pytest.mark.parametrize("preset", ["corrected", "literal"])
def test_batched_core_equals_single_agent_calls(preset):
    """N agents in one call == N calls with one agent each (≤ 1e-12), over many steps."""
    sc = config.load("paper", {"controller": {"preset": preset}, "observer": {"scheme": (
        "semi_implicit" if preset == "corrected" else "explicit")}})  # fmt: skip
    p = sim.controller_params(sc)
    p = replace(p, probe_amplitude=(0.1, 0.2))
    rng = np.random.default_rng(7)
    n, k = 5, 3
    ids = np.arange(1, n + 1)
    pose0 = rng.normal(size=(n, 3))
    wc0, wa0 = rng.normal(size=(n, 6)), 0.1 * rng.normal(size=(n, 3, 2))
    batch = controller.init_state(ids, pose0, wc0, wa0)
    singles = [
        controller.init_state(ids[i : i + 1], pose0[i : i + 1], wc0[i : i + 1],
                              wa0[i : i + 1])
        for i in range(n)
    ]  # fmt: skip
    for _ in range(50):
        inp = random_inputs(rng, n, k)
        # errors of a metre or so: the literal raw gradient stays finite over these steps
        inp = replace(
            inp, pose=pose0 + 0.05 * inp.pose, nbr_pose=pose0[:, None] + 0.3 * inp.nbr_pose
        )
        batch, out = controller.step(batch, inp, p)
        for i in range(n):
            singles[i], o = controller.step(singles[i], take(inp, i), p)
            for f in ("u_applied", "u_nominal", "e", "d_hat", "x_hat", "j_hat", "wc_norm"):
                np.testing.assert_allclose(getattr(o, f)[0], getattr(out, f)[i], rtol=1e-12,
                                           atol=1e-12)  # fmt: skip
    for i in range(n):
        np.testing.assert_allclose(singles[i].learner.w_c[0], batch.learner.w_c[i], rtol=1e-12)
        np.testing.assert_allclose(singles[i].learner.w_a[0], batch.learner.w_a[i], rtol=1e-12)


def test_command_is_nominal_minus_estimate():
    sc = config.load("paper")
    p = sim.controller_params(sc)
    rng = np.random.default_rng(0)
    st = controller.init_state(np.arange(1, 4), rng.normal(size=(3, 3)),
                               rng.normal(size=(3, 6)), rng.normal(size=(3, 3, 2)))  # fmt: skip
    st = replace(st, obs=replace(st.obs, d_hat=np.array([[1.0, 2.0], [0.0, 0.5], [-1, 0]])))
    inp = replace(random_inputs(rng, 3, 2), pose=st.obs.x_hat.copy())
    _, out = controller.step(st, inp, p)
    np.testing.assert_allclose(out.u_applied, out.u_nominal - out.d_hat, atol=1e-15)
    _, out2 = controller.step(st, inp, replace(p, compensate=False))
    np.testing.assert_array_equal(out2.u_applied, out2.u_nominal)


def test_feedforward_is_the_weighted_mean_of_neighbour_commands():
    sc = config.load("paper")
    p = replace(sim.controller_params(sc), learn=False)
    st = controller.init_state(np.array([1]), np.zeros((1, 3)), np.zeros((1, 6)),
                               np.zeros((1, 3, 2)))  # fmt: skip
    inp = controller.Inputs(
        pose=np.zeros((1, 3)), nbr_pose=np.zeros((1, 2, 3)),
        nbr_u=np.array([[[1.0, 0.2], [0.4, -0.4]]]), nbr_weight=np.array([[1.0, 3.0]]),
        nbr_follower=np.array([[False, True]]),
    )  # fmt: skip
    p = replace(p, probe_amplitude=(0.0, 0.0))
    _, out = controller.step(st, inp, p)
    np.testing.assert_allclose(out.u_nominal, [[(1.0 + 3 * 0.4) / 4, (0.2 - 3 * 0.4) / 4]])
    _, out = controller.step(st, inp, replace(p, feedforward="off"))
    np.testing.assert_array_equal(out.u_nominal, 0.0)
    _, out = controller.step(st, inp, replace(p, feedforward="leader", leader_command=(0.5, 0.05)))
    np.testing.assert_array_equal(out.u_nominal, [[0.5, 0.05]])


def short(sc_name="paper", steps=6000, **over):
    sc = config.load(sc_name, over or None)
    res = sim.simulate(sc, steps=steps)
    return res, report.run_metrics(res)


def test_closed_loop_reaches_consensus_and_estimates_the_wind():
    _, m = short(steps=12000)
    assert m["diverged_at_s"] is None
    c = m["consensus_metrics"]
    assert c["ss_pos_m"] < 0.02 and c["ss_ori_rad"] < 0.01
    assert m["observer_metrics"]["1"]["steady"] < 0.02


def test_negative_control_without_compensation_the_error_stays_large():
    """Premise: the wind reaches the plant; with d̂ not applied the followers miss the bound."""
    res, m = short(steps=12000, controller={"compensate": False})
    # the observer still estimates the wind well: the premise holds, only the use is off
    assert m["observer_metrics"]["1"]["steady"] < 0.05
    assert np.abs(res.d[:, 0, 1:]).max() > 1.0
    assert m["consensus_metrics"]["ss_pos_m"] > 0.05  # 2.5x the bound of the twin above


def test_literal_algorithm_as_printed_does_not_reach_consensus():
    _, m = short("paper_literal", steps=12000)
    c = m["consensus_metrics"]
    assert m["diverged_at_s"] is not None or c["ss_pos_m"] > 0.5


def hold_setup(p):
    st = controller.init_state(np.array([1, 2]), np.zeros((2, 3)), np.full((2, 6), 2.0),
                               np.full((2, 3, 2), 0.1))  # fmt: skip
    st = replace(st, obs=replace(st.obs, d_hat=np.array([[1.0, 2.0], [0.5, -0.25]])))
    inp = controller.Inputs(
        pose=np.array([[0.01, 0.0, 0.0], [0.0, 0.02, 0.1]]),
        nbr_pose=np.array([[[1.0, 0.5, 0.2]], [[-1.0, 0.3, 0.0]]]),
        nbr_u=np.full((2, 1, 2), 0.4), nbr_weight=np.ones((2, 1)),
        nbr_follower=np.zeros((2, 1), bool),
    )  # fmt: skip
    return st, inp


@pytest.mark.parametrize("how", ["flag", "no_neighbour"])
def test_holding_flies_minus_d_hat_and_the_observer_is_told_that_command(how):
    """A held agent flies u = −d̂ (saturated and float32-rounded like any command), u_nom = 0,
    and the observer predicts with exactly that command; the other agent is unaffected."""
    p = replace(sim.controller_params(config.load("paper")), u_max=(0.8, 1.5),
                command_float32=True)  # fmt: skip
    st, inp = hold_setup(p)
    if how == "flag":
        held_inp = replace(inp, hold=np.array([True, False]))
    else:
        held_inp = replace(inp, nbr_weight=np.array([[0.0], [1.0]]))
    st1, out = controller.step(st, held_inp, p)
    _, ref = controller.step(st, inp, p)
    assert out.held.tolist() == [True, False]
    np.testing.assert_array_equal(out.u_nominal[0], 0.0)
    want = np.clip(-out.d_hat[0], -np.array(p.u_max), np.array(p.u_max))
    np.testing.assert_array_equal(out.u_applied[0], want.astype(np.float32).astype(float))
    assert out.u_applied[0, 0] == pytest.approx(-0.8, abs=1e-7)  # premise: it saturated
    np.testing.assert_array_equal(out.u_applied[1], ref.u_applied[1])
    # the observer's prediction used the command flown
    obs_c, xi = controller.observer.correct(st.obs, inp.pose, p.observer, p.dt_s)
    pred = controller.observer.predict(obs_c, inp.pose, out.u_applied, xi, p.observer, p.dt_s)
    np.testing.assert_array_equal(st1.obs.x_hat, pred.x_hat)
    # nothing is learnt across a held tick: the next step leaves agent 1's weights alone
    st2, _ = controller.step(st1, inp, p)
    np.testing.assert_array_equal(st2.learner.w_c[0], st1.learner.w_c[0])
    np.testing.assert_array_equal(st2.learner.w_a[0], st1.learner.w_a[0])
    assert not np.array_equal(st2.learner.w_c[1], st1.learner.w_c[1])


def test_restart_restores_weights_and_restarts_the_observer_of_the_masked_agents():
    p = sim.controller_params(config.load("paper"))
    st, inp = hold_setup(p)
    st, _ = controller.step(st, inp, p)
    st, _ = controller.step(st, inp, p)
    ck = (np.full((2, 6), 7.0), np.full((2, 3, 2), -0.2))
    r = controller.restart(st, np.array([False, True]), weights=ck)
    np.testing.assert_array_equal(r.learner.w_c, [st.learner.w_c[0], ck[0][1]])
    np.testing.assert_array_equal(r.learner.m_c[1], 0.0)
    r0 = controller.restart(st)  # the guard's reset: initial weights for all
    np.testing.assert_array_equal(r0.learner.w_a, st.w_a0)
    pose = np.array([[5.0, 6.0, 0.3], [7.0, 8.0, -0.3]])
    rb = controller.restart(st, np.array([True, False]), pose=pose, keep_learner=True)
    np.testing.assert_array_equal(rb.learner.w_c, st.learner.w_c)
    np.testing.assert_array_equal(rb.obs.x_hat[0], pose[0])
    np.testing.assert_array_equal(rb.obs.d_hat[0], 0.0)
    np.testing.assert_array_equal(rb.obs.x_hat[1], st.obs.x_hat[1])
    assert rb.has_prev.tolist() == [False, True]


def test_a_flown_command_and_a_skipped_sample_are_the_observers_own_steps():
    """What a late real-time agent does between steps (swarm.observer_command "reported"):
    ``amend_command`` makes X̂(k+1) the prediction with the command the vehicle flew instead
    of the one sent; ``observe`` is one correct + predict at a sample it did not step, nothing
    learned. The other agent of the batch keeps its bits."""
    p = sim.controller_params(config.load("paper"))
    st0, inp = hold_setup(p)
    st, out = controller.step(st0, inp, p)
    flown = out.u_applied.copy()
    flown[1] += (0.3, -0.1)
    rows = np.array([1])
    am = controller.amend_command(st, rows, (flown - out.u_applied)[rows], p)
    obs_c, xi = controller.observer.correct(st0.obs, inp.pose, p.observer, p.dt_s)
    want = controller.observer.predict(obs_c, inp.pose, flown, xi, p.observer, p.dt_s)
    np.testing.assert_allclose(am.obs.x_hat[1], want.x_hat[1], rtol=0, atol=1e-15)
    assert np.abs(am.obs.x_hat[1] - st.obs.x_hat[1]).max() > 1e-4  # it did change
    np.testing.assert_array_equal(am.obs.x_hat[0], st.obs.x_hat[0])
    np.testing.assert_array_equal(am.obs.d_hat, st.obs.d_hat)
    # a skipped sample X(k+1): observed with the command in force, nothing else touched
    pose1 = inp.pose + np.array([[0.004, 0.001, 0.002], [0.003, -0.002, 0.001]])
    u = np.array([[0.7, 0.2]])
    ob = controller.observe(am, rows, pose1[rows], u, p)
    obs_c1, xi1 = controller.observer.correct(am.obs, pose1, p.observer, p.dt_s)
    want1 = controller.observer.predict(obs_c1, pose1, np.repeat(u, 2, 0), xi1, p.observer,
                                        p.dt_s)  # fmt: skip
    for name in ("x_hat", "d_hat", "theta_prev", "xi_prev"):
        np.testing.assert_array_equal(getattr(ob.obs, name)[1], getattr(want1, name)[1])
        np.testing.assert_array_equal(getattr(ob.obs, name)[0], getattr(am.obs, name)[0])
    assert ob.k == am.k and ob.learner is am.learner and ob.z_prev is am.z_prev


def test_nothing_is_learned_across_a_gap():
    """``forget_transition``: the agent whose samples are more than a tick apart does not
    update its weights at the next step; the other agent of the batch does."""
    p = sim.controller_params(config.load("paper"))
    st, inp = hold_setup(p)
    st, _ = controller.step(st, inp, p)
    gap = controller.forget_transition(st, np.array([0]))
    nxt, _ = controller.step(gap, inp, p)
    np.testing.assert_array_equal(nxt.learner.w_c[0], st.learner.w_c[0])
    np.testing.assert_array_equal(nxt.learner.w_a[0], st.learner.w_a[0])
    assert not np.array_equal(nxt.learner.w_c[1], st.learner.w_c[1])
    learnt, _ = controller.step(st, inp, p)  # negative control: without the gap it learns
    assert not np.array_equal(learnt.learner.w_c[0], st.learner.w_c[0])


def test_nothing_is_learned_across_a_change_of_the_neighbours_in_use():
    """A follower with two in-neighbours: while one of them is missing for a tick, the
    consensus error jumps with no motion; neither the transition into that tick nor the one
    out of it is learned from (d_i + a_i0 changed), the ticks around it are."""
    p = sim.controller_params(config.load("paper"))
    st = controller.init_state(np.array([1]), np.zeros((1, 3)), np.full((1, 6), 2.0),
                               np.full((1, 3, 2), 0.1))  # fmt: skip
    both = controller.Inputs(
        pose=np.array([[0.01, 0.0, 0.0]]), nbr_pose=np.array([[[1.0, 0.5, 0.2], [-2.0, 1.0, 0.1]]]),
        nbr_u=np.full((1, 2, 2), 0.4), nbr_weight=np.array([[1.0, 1.0]]),
        nbr_follower=np.array([[True, False]]),
    )  # fmt: skip
    one = replace(both, nbr_weight=np.array([[1.0, 0.0]]))
    learnt = []
    for inp in (both, both, one, both, both):
        nxt, _ = controller.step(st, inp, p)
        learnt.append(not np.array_equal(nxt.learner.w_c, st.learner.w_c))
        st = nxt
    assert learnt == [False, True, False, False, True]  # the first: no transition yet


def test_kanayama_baseline_is_zero_at_consensus_and_steers_toward_the_neighbours():
    p = replace(sim.controller_params(config.load("paper")), applied="kanayama",
                probe_amplitude=(0.0, 0.0), learn=False, compensate=False)  # fmt: skip
    st = controller.init_state(np.array([1]), np.zeros((1, 3)), np.zeros((1, 6)),
                               np.zeros((1, 3, 2)))  # fmt: skip

    def cmd(nbr):
        inp = controller.Inputs(
            pose=np.zeros((1, 3)), nbr_pose=np.array([[nbr]]), nbr_u=np.array([[[0.5, 0.05]]]),
            nbr_weight=np.array([[2.0]]), nbr_follower=np.array([[False]]),
        )  # fmt: skip
        return controller.step(st, inp, p)[1].u_nominal[0]

    np.testing.assert_allclose(cmd([0.0, 0.0, 0.0]), [0.5, 0.05])  # feed-forward only
    assert cmd([1.0, 0.0, 0.0])[0] > 0.5  # neighbours ahead: speed up
    assert cmd([0.0, 1.0, 0.0])[1] > 0.05  # neighbours to the left: turn left
    kx = p.kanayama_gains[0]
    np.testing.assert_allclose(cmd([0.4, 0.0, 0.0])[0], 0.5 + kx * 0.4)  # x_e = −z1/c = 0.4
