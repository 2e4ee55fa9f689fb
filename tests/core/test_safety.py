"""The separation layer (``swarm_ctl.core.safety``): the projection against hand-computed cases,
the discrete barrier condition whenever a command meets it (hypothesis), and two vehicles on
the SITL's own plant held apart, with the negative control (the layer off) colliding."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_common import vehicle
from swarm_ctl.core.safety import SafetyParams, filter_commands, point_velocity

P = SafetyParams(min_separation_m=1.0, horizon_s=0.5, margin_m=0.1, lookahead_m=0.2)
DT = 0.005


def _one(pose, u, others, coop=True, q_other=None, d_hat=(0.0, 0.0), p=P, u_max=(math.inf,) * 2):
    others = np.asarray(others, dtype=float)[None]
    k = others.shape[1]
    q = np.zeros((1, k, 2)) if q_other is None else np.asarray(q_other, dtype=float)[None]
    return filter_commands(
        np.asarray([pose], dtype=float),
        np.asarray([u], dtype=float),
        np.asarray([d_hat], dtype=float),
        others,
        q,
        np.full((1, k), coop),
        np.ones((1, k), dtype=bool),
        np.zeros((1, k)),
        p,
        DT,
        u_max,
    )


def test_head_on_cooperating_pair_gets_the_hand_computed_speed():
    # own L = (0.2, 0), other's L = (2 − 0.2, 0): d = (−1.6, 0), R = 1 + 0.4 + 0.1 = 1.5,
    # h = 2.56 − 2.25 = 0.31, γ = 0.005/0.5 = 0.01; half share: 2T d·q ≥ −γh/2
    # −0.016 q_x ≥ −0.00155  →  q_x ≤ 0.096875, and q = (v, ℓw) here: v = 0.096875, w = 0
    out = _one((0.0, 0.0, 0.0), (1.0, 0.0), [(2.0, 0.0, math.pi)])
    assert out.u[0, 0] == pytest.approx(0.096875, abs=1e-12)
    assert out.u[0, 1] == pytest.approx(0.0, abs=1e-12)
    assert bool(out.active[0]) and not bool(out.infeasible[0])
    assert out.du[0] == pytest.approx(1.0 - 0.096875)


def test_non_cooperating_vehicle_takes_the_whole_condition_with_its_velocity():
    # the same geometry, the other (a leader) closing at 0.5 m/s: the full condition
    # −0.016 q_x ≥ −γh + 2T d·q̂ = −0.0031 + (−0.016)(−0.5) → q_x ≤ (0.0031 − 0.008)/0.016
    out = _one((0.0, 0.0, 0.0), (1.0, 0.0), [(2.0, 0.0, math.pi)], coop=False,
               q_other=[(-0.5, 0.0)])  # fmt: skip
    assert out.u[0, 0] == pytest.approx((0.0031 - 0.008) / 0.016, abs=1e-12)  # backs off


def test_disturbance_is_part_of_the_velocity_flown():
    # the vehicle flies u + d̂: with d̂_v = 0.5 the same bound on the flown speed leaves
    # u_v = 0.096875 − 0.5
    out = _one((0.0, 0.0, 0.0), (1.0, 0.0), [(2.0, 0.0, math.pi)], d_hat=(0.5, 0.0))
    assert out.u[0, 0] == pytest.approx(0.096875 - 0.5, abs=1e-12)


def test_abeam_vehicle_is_avoided_with_the_yaw_rate_through_the_lookahead_point():
    # another vehicle to the left, closing: v cannot help (d ⟂ e), the look-ahead point turns
    # away: the command turns right (w < 0), v unchanged
    out = _one((0.0, 0.0, 0.0), (0.0, 0.0), [(0.2, 1.3, -math.pi / 2)], coop=False,
               q_other=[(0.0, -1.0)])  # fmt: skip
    assert out.u[0, 1] < 0.0
    assert out.u[0, 0] == pytest.approx(0.0, abs=1e-9)


def test_far_vehicles_change_nothing_bit_for_bit():
    u = (0.731, -0.123)
    out = _one((0.0, 0.0, 0.3), u, [(30.0, 5.0, 1.0), (-20.0, 1.0, 0.0)])
    assert not out.active.any()
    assert tuple(out.u[0]) == u


def test_limits_bound_the_fallback_and_flag_infeasible():
    # a non-cooperating vehicle closing fast head-on; |v| ≤ 0.1 cannot evade it
    out = _one((0.0, 0.0, 0.0), (0.0, 0.0), [(1.6, 0.0, math.pi)], coop=False,
               q_other=[(-5.0, 0.0)], u_max=(0.1, 0.01))  # fmt: skip
    assert bool(out.infeasible[0])
    assert abs(out.u[0, 0]) <= 0.1 + 1e-12 and abs(out.u[0, 1]) <= 0.01 + 1e-12
    assert out.u[0, 0] == pytest.approx(-0.1)  # backs away as fast as it may


def _conditions(pose, u, d_hat, others, q_other, coop, p=P):
    """(K,) slack of 2T d·q ≥ b recomputed from the docstring's formulas (≥ 0: met)."""
    ell = p.lookahead_m
    lp = pose[:2] + ell * np.array([math.cos(pose[2]), math.sin(pose[2])])
    q = point_velocity(np.asarray(pose), np.asarray(u) + np.asarray(d_hat), ell)
    gamma = DT / p.horizon_s
    big_r = p.min_separation_m + 2 * ell + p.margin_m
    out = []
    for o, qo, c in zip(others, q_other, coop, strict=True):
        lo = np.array(o[:2]) + ell * np.array([math.cos(o[2]), math.sin(o[2])])
        d = lp - lo
        h = d @ d - big_r**2
        b = -0.5 * gamma * h if c else -gamma * h + 2 * DT * d @ np.asarray(qo)
        out.append(2 * DT * d @ q - b)
    return np.array(out)


coord = st.floats(-4.0, 4.0)
angle = st.floats(-math.pi, math.pi)
speed = st.floats(-3.0, 3.0)


@settings(max_examples=300, deadline=None)
@given(
    pose=st.tuples(st.just(0.0), st.just(0.0), angle),
    u=st.tuples(speed, speed),
    d_hat=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    others=st.lists(st.tuples(coord, coord, angle), min_size=1, max_size=6),
    data=st.data(),
)
def test_filtered_command_meets_every_condition_whenever_feasible(pose, u, d_hat, others, data):
    k = len(others)
    q_other = data.draw(st.lists(st.tuples(speed, speed), min_size=k, max_size=k))
    coop = data.draw(st.lists(st.booleans(), min_size=k, max_size=k))
    out = _one(pose, u, others, coop=np.array(coop), q_other=q_other, d_hat=d_hat)
    before = _conditions(pose, u, d_hat, others, q_other, coop)
    if (before >= 0).all():  # nothing to do: the command is left exactly as it was
        assert not out.active[0] and tuple(out.u[0]) == tuple(u)
        return
    if out.infeasible[0]:
        return
    after = _conditions(pose, out.u[0], d_hat, others, q_other, coop)
    assert (after >= -1e-9 * (1 + np.abs(after).max())).all()
    # least change: no feasible point of a grid around u is closer (Δv² + λ²Δw², λ = 1)
    cost = float(((out.u[0] - np.asarray(u)) ** 2).sum())
    for dv in np.linspace(-4, 4, 17):
        for dw in np.linspace(-20, 20, 17):
            c = np.asarray(u) + np.array([dv, dw])
            if (_conditions(pose, c, d_hat, others, q_other, coop) >= 0).all():
                assert dv * dv + dw * dw >= cost - 1e-9


def _fly_pair(on: bool, steps: int = 800) -> float:
    """Two vehicles on the SITL's plant driven head-on at 1 m/s (with a crossing offset and a
    constant wind in the speed channel known to the layer); the smallest centre distance."""
    plant = vehicle.initial_state(np.array([[0.0, 0.0, 0.0], [4.0, 0.3, math.pi]]))
    d = np.array([[0.2, 0.0], [0.2, 0.0]])
    best = math.inf
    for _ in range(steps):
        pose = plant.pose
        u = np.array([[1.0, 0.0], [1.0, 0.0]])
        if on:
            others = pose[[1, 0]][:, None, :]
            out = filter_commands(pose, u, d, others, np.zeros((2, 1, 2)),
                                  np.ones((2, 1), bool), np.ones((2, 1), bool), np.zeros((2, 1)),
                                  P, DT)  # fmt: skip
            u = out.u
        plant = vehicle.step(plant, u, d, DT)
        best = min(best, float(np.linalg.norm(plant.pose[0, :2] - plant.pose[1, :2])))
    return best


def test_two_vehicles_on_the_plant_are_held_apart_and_collide_without_the_layer():
    assert _fly_pair(on=True) >= P.min_separation_m
    assert _fly_pair(on=False) < P.min_separation_m  # negative control: they pass within r


def _holonomic(u_lat, others_q, vmax=math.inf):
    """One multicopter at the origin heading east, flying 0 forward and lateral ``u_lat``
    (None: without the lateral channel), a non-cooperating vehicle 1.3 m to its left (north)
    closing at 1 m/s."""
    return filter_commands(
        np.zeros((1, 3)),
        np.zeros((1, 2)),
        np.zeros((1, 2)),
        np.array([[[0.0, 1.3, 0.0]]]),
        np.asarray(others_q, dtype=float)[None],
        np.zeros((1, 1), dtype=bool),
        np.ones((1, 1), dtype=bool),
        np.zeros((1, 1)),
        P,
        DT,
        (vmax, math.inf),
        "holonomic",
        None if u_lat is None else np.array([u_lat]),
    )


def test_multicopter_lateral_channel_meets_the_abeam_condition_by_hand():
    """R = r + margin = 1.1 m, d = (0, −1.3): h = 1.69 − 1.21 = 0.48, γ = T/0.5 = 0.01; the
    whole condition (the other does not cooperate) 2T d·q ≥ −γh + 2T d·q_j with q_j = (0, −1)
    reads −2.6 T y ≥ −γh + 2.6 T, so the velocity to the left y ≤ −1 + γh/(2.6 T) = −0.631 m/s
    (to the right, away from it, as fast as it closes less what the barrier allows); the
    forward speed and the yaw rate untouched."""
    res = _holonomic(0.0, [[0.0, -1.0]])
    gamma, h = DT / 0.5, 1.3**2 - 1.1**2
    want = -1.0 + gamma * h / (2 * 1.3 * DT)
    assert res.active[0] and not res.infeasible[0]
    assert res.u_lat is not None and res.u_lat[0] == pytest.approx(want, abs=1e-12)
    assert res.u[0, 0] == pytest.approx(0.0, abs=1e-12) and res.u[0, 1] == 0.0
    assert res.du[0] == pytest.approx(abs(want), abs=1e-12)
    # a lateral command of -2 m/s compensates a wind of 2 m/s from the right: the vehicle's
    # expected lateral velocity is still 0, and the layer's change the same
    windy = _holonomic(-2.0, [[0.0, -1.0]])
    assert windy.u_lat is not None and windy.u_lat[0] == pytest.approx(-2.0 + want, abs=1e-12)


def test_without_the_lateral_channel_an_abeam_approach_cannot_be_met():
    """The negative control: v moves the multicopter only along its heading, which does not
    change d·q for a vehicle abeam: no feasible command, and the lateral stays as it was."""
    res = _holonomic(None, [[0.0, -1.0]])
    assert res.infeasible[0] and res.u_lat is None


def test_the_lateral_command_is_held_within_the_speed_limit():
    res = _holonomic(0.0, [[0.0, -3.0]], vmax=1.0)  # needs −2.63 m/s: only −1 allowed
    assert res.u_lat is not None and res.u_lat[0] == pytest.approx(-1.0, abs=1e-12)
    assert res.infeasible[0]


@pytest.mark.parametrize("model", ["unicycle", "holonomic"])
@pytest.mark.parametrize("u_max", [(math.inf, math.inf), (1.5, 2.0)])
def test_vehicles_out_of_reach_in_altitude_change_no_bit(model, u_max):
    """A vehicle with Δz² ≥ R² never constrains (the agent leaves it out of its view,
    agent/separation.py): interleaved with the others, anywhere and however many, the result
    is the same bits, with and without limits, in both models (the candidates it would add are
    all NaN, the order of the others is kept)."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        k = int(rng.integers(1, 10))
        pose = rng.uniform(-1, 1, (1, 3))
        u = rng.uniform(-2, 2, (1, 2))
        d = rng.uniform(-0.3, 0.3, (1, 2))
        oth = rng.uniform(-2, 2, (1, k, 3))
        q = rng.uniform(-1, 1, (1, k, 2))
        coop = rng.random((1, k)) < 0.7
        lat = rng.uniform(-1, 1, 1) if model == "holonomic" else None
        args = (P, DT, u_max, model, lat)
        base = filter_commands(pose, u, d, oth, q, coop, np.ones((1, k), bool), np.zeros((1, k)),
                               *args)  # fmt: skip
        extra = int(rng.integers(1, 12))
        at = np.sort(rng.integers(0, k + 1, extra))
        far = rng.uniform(-2, 2, (1, extra, 3))

        def ins(a: np.ndarray, b: np.ndarray, at: np.ndarray = at) -> np.ndarray:
            return np.insert(a, at, b, axis=1)

        dz = ins(np.zeros((1, k)), np.full((1, extra), 2.0))  # R = 1.5 m (1.1 m) < 2 m
        more = filter_commands(pose, u, d, ins(oth, far), ins(q, np.ones((1, extra, 2))),
                               ins(coop, np.zeros((1, extra), bool)),
                               np.ones((1, k + extra), bool), dz, *args)  # fmt: skip
        for a, b in ((base.u, more.u), (base.active, more.active), (base.du, more.du),
                     (base.infeasible, more.infeasible)):  # fmt: skip
            assert np.array_equal(a, b)
        if lat is not None:
            assert np.array_equal(base.u_lat, more.u_lat)
