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
    assert m["consensus_metrics"]["ss_pos_m"] > 0.2


def test_literal_algorithm_as_printed_does_not_reach_consensus():
    _, m = short("paper_literal", steps=12000)
    c = m["consensus_metrics"]
    assert m["diverged_at_s"] is not None or c["ss_pos_m"] > 0.5
