"""The numerical guard: caught at the step it appears, learner reset, counted; saturation."""

from dataclasses import replace

import numpy as np

from swarm_ctl import config, report, sim
from swarm_ctl.core import controller


def one_agent(p):
    st = controller.init_state(
        np.array([1]), np.zeros((1, 3)), np.full((1, 6), 2.0), np.full((1, 3, 2), 0.1)
    )
    inp = controller.Inputs(
        pose=np.zeros((1, 3)), nbr_pose=np.array([[[1.0, 0.5, 0.2]]]), nbr_u=np.zeros((1, 1, 2)),
        nbr_weight=np.ones((1, 1)), nbr_follower=np.zeros((1, 1), bool),
    )  # fmt: skip
    return st, inp


def test_non_finite_weights_reset_to_the_initial_ones_and_are_counted():
    p = sim.controller_params(config.load("paper"))
    st, inp = one_agent(p)
    st, out = controller.step(st, inp, p)
    assert not out.guard.any() and st.guard_count[0] == 0
    broken = replace(st, learner=replace(st.learner, w_a=np.full((1, 3, 2), np.nan)))
    st2, out2 = controller.step(broken, inp, p)
    assert out2.guard[0] and st2.guard_count[0] == 1
    np.testing.assert_array_equal(st2.learner.w_a, st.w_a0)
    np.testing.assert_array_equal(st2.learner.w_c, st.w_c0)
    assert np.isfinite(out2.u_applied).all()
    # without the guard the NaN goes straight to the vehicle
    _, out3 = controller.step(broken, inp, replace(p, guard=False))
    assert np.isnan(out3.u_applied).any()


def test_exploding_weights_trip_the_guard_before_they_are_non_finite():
    p = sim.controller_params(config.load("paper"))
    st, inp = one_agent(p)
    big = replace(st, learner=replace(st.learner, w_c=np.full((1, 6), 1e7)))
    st2, out = controller.step(big, inp, p)
    assert out.guard[0] and np.all(st2.learner.w_c == st.w_c0)


def test_commands_are_saturated_to_the_vehicle_limits():
    p = replace(sim.controller_params(config.load("paper")), u_max=(0.3, 0.1))
    st, inp = one_agent(p)
    inp = replace(inp, nbr_pose=np.array([[[50.0, -40.0, 2.0]]]))
    _, out = controller.step(st, inp, p)
    assert np.all(np.abs(out.u_applied) <= [0.3, 0.1])
    assert np.abs(out.u_nominal).max() > 0.3  # the nominal law asked for more


def test_guard_catches_the_literal_algorithm_where_it_diverges():
    """The printed algorithm ends in NaN; with the guard on it is caught and never goes non-finite."""
    sc = config.load("paper_literal")
    raw = sim.simulate(sc)
    assert raw.diverged_step[0] >= 0  # premise: the literal algorithm does diverge here
    guarded = sim.simulate(config.load("paper_literal", {"controller": {"guard": True}}))
    assert guarded.diverged_step[0] == -1
    assert guarded.guard_count[0].sum() > 0
    first = guarded.first_guard_step[0]
    assert 0 <= first[first >= 0].min() < raw.diverged_step[0]
    assert np.isfinite(guarded.pose).all() and np.isfinite(guarded.u).all()
    assert report.run_metrics(guarded)["guard_resets"] == guarded.guard_count[0].tolist()
