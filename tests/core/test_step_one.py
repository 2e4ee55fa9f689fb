"""controller.step for a batch of one (``step_one``, Python floats) against the batch code
(``step_batch``, numpy): the same bits, tick after tick, for every preset and the variants an
agent can fly; unusual ticks (holding, the guard) fall back to the batch code."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from swarm_ctl import config
from swarm_ctl.config import controller_params, initial_weights
from swarm_ctl.core import controller, step_one
from swarm_ctl.core.learning import LearnerParams
from swarm_ctl.core.observer import ObserverParams


def _params(preset: str) -> tuple[config.Scenario, controller.ControllerParams]:
    sc = config.load(None, {"controller": {"preset": preset}})
    return sc, controller_params(sc, wire_float32=True)


def _variants():
    out = []
    for preset in config.PRESETS:
        out.append((preset, {}, {}, {}))
    base = "policy_iteration"
    out += [
        (base, {"applied": "critic"}, {}, {}),
        (base, {"feedforward": "leader"}, {}, {}),
        (base, {"feedforward": "off", "compensate": False}, {}, {}),
        (base, {"u_max": (0.6, 0.3), "command_float32": False}, {}, {}),
        (base, {"probe_amplitude": (0.0, 0.0), "learn": False}, {}, {}),
        ("corrected", {}, {"optimizer": "sgd", "features": "global"}, {}),
        ("corrected", {}, {"optimizer": "heavy_ball", "normalized": False}, {}),
        ("corrected", {"applied": "critic"}, {"features": "global"}, {}),
        (base, {}, {"s_ii": np.diag([2.0, 0.5, 3.0]), "r_ii": np.diag([0.7, 1.3])}, {}),
        (base, {}, {"r_ij": np.diag([0.2, 4.0])}, {}),
        (base, {}, {"r_ij": np.diag([0.2, 4.0]), "neighbour_cost": False}, {}),
        (base, {}, {}, {"kind": "leso"}),
        (base, {}, {}, {"scheme": "explicit", "inner_gain": "one_minus_gamma"}),
        # the velocity-loop model (docs/multicopter.md): unicycle lag, multicopter
        (base, {}, {}, {"model_lag_s": 0.3}),
        (base, {"compensate": False}, {}, {"model_lag_s": 0.3, "kind": "leso"}),
        (base, {}, {}, {"model_lag_s": 0.6, "model_frame": "multicopter"}),
        (
            base,
            {"u_max": (0.6, 0.3), "command_float32": False},
            {},
            {"model_lag_s": 0.3, "model_frame": "multicopter"},
        ),
        (base, {"compensate": False}, {}, {"model_lag_s": 1.0, "model_frame": "multicopter"}),
    ]
    return out


def _run(p, sc, steps: int, seed: int, fast: bool, holds: bool, swaps: bool = False):
    """A follower with two in-neighbours (one the leader) on a noisy trajectory; ``swaps``:
    of equal weight, one missing at ticks 29 m + 10 and the other at 29 m + 11."""
    rng = np.random.default_rng(seed)
    ids = np.array([2])
    pose = np.array([[0.3, -0.8, 2.9]])
    w0 = initial_weights(sc, ids, pose[:, 2])
    st = controller.init_state(ids, pose, *w0)
    stepper = controller.step if fast else controller.step_batch
    nbr = np.array([[[1.0, 0.5, -2.8], [2.0, -1.0, 1.0]]])
    history = []
    for k in range(steps):
        pose = pose + rng.normal(scale=0.01, size=(1, 3))
        pose[0, 2] = (pose[0, 2] + np.pi) % (2 * np.pi) - np.pi  # MAVLink yaw is wrapped
        nbr = nbr + rng.normal(scale=0.01, size=nbr.shape)
        w = np.array([[1.0, 0.5]])
        if swaps:
            w = {10: np.array([[1.0, 0.0]]), 11: np.array([[0.0, 1.0]])}.get(
                k % 29, np.array([[1.0, 1.0]])
            )
        if holds and k % 37 in (5, 6):
            w = np.zeros((1, 2))  # both neighbours missing: the agent holds
        elif holds and k % 23 == 3:
            w = np.array([[0.0, 0.5]])  # one missing
        inp = controller.Inputs(
            pose=pose,
            nbr_pose=nbr,
            nbr_u=rng.normal(scale=0.3, size=(1, 2, 2)),
            nbr_weight=w,
            nbr_follower=np.array([[True, False]]),
            hold=np.array([holds and k % 41 == 7]),
        )
        st, out = stepper(st, inp, p)
        history.append((st, out))
    return history


def _flat(obj, prefix=""):
    """Every array of a (nested) dataclass, by name."""
    items = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if hasattr(v, "__dataclass_fields__"):
            items.update(_flat(v, f"{prefix}{f.name}."))
        elif isinstance(v, tuple) and v and isinstance(v[0], np.ndarray):
            for i, x in enumerate(v):
                items[f"{prefix}{f.name}[{i}]"] = x
        elif v is not None:
            items[prefix + f.name] = np.asarray(v)
    return items


def _assert_same(a, b, where: str) -> None:
    fa, fb = _flat(a), _flat(b)
    assert fa.keys() == fb.keys(), where
    for name in fa:
        x, y = fa[name], fb[name]
        assert x.shape == y.shape and x.dtype == y.dtype, f"{where}: {name}"
        # bit for bit: values, NaN positions and the sign of zeros
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{where}: {name} {x} {y}"
        if x.dtype.kind == "f":
            assert np.array_equal(np.signbit(x), np.signbit(y)), f"{where}: {name} sign"


@pytest.mark.parametrize("preset,ctl,lrn,obs", _variants())
def test_step_one_is_bit_identical_to_the_batch_code(preset, ctl, lrn, obs):
    sc, p = _params(preset)
    p = replace(p, **ctl)
    if lrn:
        p = replace(p, learner=replace(p.learner, **lrn))
    if obs:
        p = replace(p, observer=replace(p.observer, **obs))
    assert step_one.supported(p), "this variant must take the fast path"
    for holds in (False, True):
        fast = _run(p, sc, 300, 7, True, holds)
        ref = _run(p, sc, 300, 7, False, holds)
        for k, ((sf, of), (sr, orf)) in enumerate(zip(fast, ref, strict=True)):
            _assert_same(sf, sr, f"{preset} {ctl} {lrn} {obs} holds={holds} tick {k} state")
            _assert_same(of, orf, f"{preset} {ctl} {lrn} {obs} holds={holds} tick {k} output")


@pytest.mark.parametrize("preset", ["policy_iteration", "corrected"])
def test_nothing_is_learned_where_another_neighbour_took_a_missing_ones_place(preset):
    """Two in-neighbours of equal weight, one missing at k − 1 and the other at k: the
    weights' sum is the same, but the consensus error jumps with no motion (another
    neighbour's pose): no learning step across it, on both paths, bit for bit alike; on
    the ticks around it the learner learns."""
    sc, p = _params(preset)
    fast = _run(p, sc, 60, 7, True, False, swaps=True)
    ref = _run(p, sc, 60, 7, False, False, swaps=True)
    for k, ((sf, of), (sr, orf)) in enumerate(zip(fast, ref, strict=True)):
        _assert_same(sf, sr, f"{preset} swaps tick {k} state")
        _assert_same(of, orf, f"{preset} swaps tick {k} output")
    for hist in (fast, ref):
        w = [st.learner.w_c for st, _ in hist]
        for k in (11, 40):  # the swaps (history[k] is the state after tick k)
            np.testing.assert_array_equal(w[k], w[k - 1])
        for k in (13, 20, 42):  # the same neighbours as at the tick before: learning
            assert not np.array_equal(w[k], w[k - 1]), k


def test_neighbour_cost_false_drops_the_neighbours_inputs_from_the_learners_cost():
    """neighbour_cost = False learns as R_ij = 0 would (both paths), and differently from
    the paper's cost (negative control: the neighbours' inputs are charged otherwise)."""
    sc, p = _params("policy_iteration")
    lp = replace(p.learner, r_ij=np.diag([0.2, 4.0]))
    for fast in (True, False):
        off = _run(replace(p, learner=replace(lp, neighbour_cost=False)), sc, 100, 7, fast, False)
        zero = _run(replace(p, learner=replace(lp, r_ij=np.zeros((2, 2)))), sc, 100, 7, fast, False)
        on = _run(replace(p, learner=lp), sc, 100, 7, fast, False)
        np.testing.assert_array_equal(off[-1][0].learner.w_c, zero[-1][0].learner.w_c)
        assert np.abs(off[-1][0].learner.w_c - on[-1][0].learner.w_c).max() > 1e-6


def test_ordinary_ticks_take_the_fast_path_and_unusual_ones_fall_back():
    sc, p = _params("policy_iteration")
    ids = np.array([1])
    pose = np.array([[0.0, 0.0, 0.3]])
    st = controller.init_state(ids, pose, *initial_weights(sc, ids, pose[:, 2]))
    inp = controller.Inputs(
        pose=pose,
        nbr_pose=np.array([[[1.0, 0.0, 0.0]]]),
        nbr_u=np.zeros((1, 1, 2)),
        nbr_weight=np.ones((1, 1)),
        nbr_follower=np.array([[False]]),
    )
    assert step_one.step_one(st, inp, p) is not None
    # holding, and a command the guard must catch: the batch code's business
    assert step_one.step_one(st, replace(inp, hold=np.array([True])), p) is None
    assert step_one.step_one(st, replace(inp, nbr_weight=np.zeros((1, 1))), p) is None
    far = replace(inp, nbr_pose=np.array([[[1e9, 0.0, 0.0]]]))
    assert step_one.step_one(st, far, p) is None
    st2, out2 = controller.step(st, far, p)
    assert out2.guard[0] and st2.guard_count[0] == 1  # the batch code's guard ran


def test_unsupported_settings_use_the_batch_code():
    _, p = _params("corrected")
    full = np.array([[1.0, 0.2, 0.0], [0.2, 1.0, 0.0], [0.0, 0.0, 1.0]])
    assert not step_one.supported(replace(p, learner=replace(p.learner, s_ii=full)))
    assert not step_one.supported(replace(p, learner=replace(p.learner, critic="lstd")))
    assert not step_one.supported(replace(p, applied="kanayama"))


def test_the_fast_path_knows_every_parameter_field():
    """A new field in the parameters disables the fast path (it would be ignored by it):
    teach step_one.py the new option (and its parity above) when this fails."""
    assert {f.name for f in fields(controller.ControllerParams)} == step_one.KNOWN_CONTROLLER
    assert {f.name for f in fields(LearnerParams)} == step_one.KNOWN_LEARNER
    assert {f.name for f in fields(ObserverParams)} == step_one.KNOWN_OBSERVER


def test_the_fast_constructor_builds_the_same_dataclass_objects():
    sc, p = _params("policy_iteration")
    (sf, of), (sr, orf) = _run(p, sc, 3, 1, True, False)[-1], _run(p, sc, 3, 1, False, False)[-1]
    for fast, ref in ((sf, sr), (of, orf), (sf.obs, sr.obs), (sf.learner, sr.learner)):
        assert type(fast) is type(ref)
        assert vars(fast).keys() == vars(ref).keys()  # every field set, nothing else
        with pytest.raises(AttributeError):  # still frozen
            fast.k = 0


@pytest.mark.parametrize("preset", ["policy_iteration", "corrected"])
def test_agents_stepped_as_one_batch_get_the_numbers_they_get_alone(preset):
    """A process flying K agents stacks their states and inputs (``stack``,
    ``batch_inputs``: rows of fewer in-neighbours padded), steps them with one call and
    splits the result (``unstack``): every agent's state and output equal, bit for bit, what
    stepping it alone gives (the fast path where it applies), through holds, a missing
    neighbour and a guard reset of one agent."""
    sc, p = _params(preset)
    rng = np.random.default_rng(3)
    degree = [1, 2, 3, 2, 1]
    ids = np.array([1, 2, 3, 1, 2])  # the paper's three followers' ids (probe phases)
    poses = rng.normal(size=(len(degree), 3))
    alone = [controller.init_state(ids[i : i + 1], poses[i : i + 1],
                                   *initial_weights(sc, ids[i : i + 1], poses[i : i + 1, 2]))
             for i in range(len(degree))]  # fmt: skip
    grouped = list(alone)
    for k in range(250):
        inps = []
        for i, kn in enumerate(degree):
            pose = poses[i : i + 1] + rng.normal(scale=0.01, size=(1, 3))
            nbr = pose[:, None, :] + rng.normal(scale=0.5, size=(1, kn, 3))
            w = rng.uniform(0.5, 1.5, size=(1, kn))
            if k % 31 == i:
                w[0, 0] = 0.0  # one neighbour missing
            if k % 47 == i:
                w[:] = 0.0  # none left: the agent holds
            if k == 120 and i == 2:
                nbr[0, 0, 0] = 1e9  # the guard resets this agent's learner
            inps.append(controller.Inputs(
                pose=pose, nbr_pose=nbr, nbr_u=rng.normal(scale=0.3, size=(1, kn, 2)),
                nbr_weight=w, nbr_follower=np.array([[j > 0 for j in range(kn)]]),
                hold=np.array([k % 53 == i]),
            ))  # fmt: skip
        outs_alone = []
        for i, inp in enumerate(inps):
            alone[i], out = controller.step(alone[i], inp, p)
            outs_alone.append(out)
        rows = [(i.pose[0].tolist(), i.nbr_pose[0].tolist(), i.nbr_u[0].tolist(),
                 i.nbr_weight[0].tolist(), i.nbr_follower[0].tolist(), bool(i.hold[0]))
                for i in inps]  # fmt: skip
        st, out = controller.step(controller.stack(grouped), controller.batch_inputs(rows), p)
        grouped = controller.unstack(st)
        for i, (o_g, o_a) in enumerate(
            zip(controller.unstack_output(out), outs_alone, strict=True)
        ):
            _assert_same(o_g, o_a, f"{preset} tick {k} agent {i} output")
            for name in ("obs", "learner", "z_prev", "f_prev", "e_prev", "du_prev", "uff_prev",
                         "gain_prev", "theta_prev", "guard_count"):  # fmt: skip
                ga, aa = getattr(grouped[i], name), getattr(alone[i], name)
                if hasattr(ga, "__dataclass_fields__"):
                    _assert_same(ga, aa, f"{preset} tick {k} agent {i} {name}")
                else:
                    assert np.array_equal(ga, aa) and np.array_equal(
                        np.signbit(ga), np.signbit(aa)), f"{preset} tick {k} agent {i} {name}"  # fmt: skip
    assert sum(int(s.guard_count[0]) for s in alone) >= 1  # the guard did fire


def test_stack_refuses_states_of_different_steps():
    sc, p = _params("policy_iteration")
    ids = np.array([1])
    pose = np.array([[0.0, 0.0, 0.3]])
    st = controller.init_state(ids, pose, *initial_weights(sc, ids, pose[:, 2]))
    inp = controller.Inputs(pose=pose, nbr_pose=np.ones((1, 1, 3)), nbr_u=np.zeros((1, 1, 2)),
                            nbr_weight=np.ones((1, 1)), nbr_follower=np.array([[False]]))  # fmt: skip
    st1, _ = controller.step(st, inp, p)
    with pytest.raises(ValueError, match="different steps"):
        controller.stack([st, st1])


@pytest.mark.parametrize("kind", ["ineso", "leso"])
@pytest.mark.parametrize("scheme", ["semi_implicit", "explicit"])
@pytest.mark.parametrize("n", [1, 3])
def test_observe_and_amend_of_a_row_equal_the_batch_code(kind, scheme, n):
    """``controller.observe`` / ``amend_command`` of one row (floats: step_one's
    ``observe_row`` / ``amend_row``) against the numpy code (``observe_batch`` and
    ``observer.amend``) on random states and samples, in a batch of one and of three (the
    other rows untouched): the same bits, 200 times over."""
    sc, p = _params("corrected")
    p = replace(p, observer=replace(p.observer, kind=kind, scheme=scheme))
    rng = np.random.default_rng(7)
    ids = np.arange(1, n + 1)
    w = initial_weights(sc, ids, np.full(n, 0.3))
    st = controller.init_state(ids, np.tile([0.5, -0.2, 0.3], (n, 1)), *w)
    for _ in range(200):
        obs = controller.ObserverState(
            x_hat=rng.normal(size=(n, 3)), d_hat=rng.normal(size=(n, 2)),
            theta_prev=rng.uniform(-4, 4, size=n), xi_prev=rng.normal(scale=0.2, size=(n, 3)),
        )  # fmt: skip
        st = replace(st, obs=obs)
        rows = np.array([rng.integers(n)])
        pose = obs.x_hat[rows] + rng.normal(scale=rng.choice([1e-3, 0.05, 1.0]), size=(1, 3))
        u = rng.normal(size=(1, 2))
        fast = controller.observe(st, rows, pose, u, p)
        ref = controller.observe_batch(st, rows, pose, u, p)
        for f in ("x_hat", "d_hat", "theta_prev", "xi_prev"):
            np.testing.assert_array_equal(getattr(fast.obs, f), getattr(ref.obs, f))
        du = rng.normal(scale=0.3, size=(1, 2))
        np.testing.assert_array_equal(
            controller.amend_command(st, rows, du, p).obs.x_hat,
            controller.observer.amend(st.obs, rows, du, p.dt_s).x_hat,
        )
    assert step_one.observe_row(st, int(rows[0]), pose, u, p) is not None  # the fast path
