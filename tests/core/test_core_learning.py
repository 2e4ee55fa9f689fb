"""Actor–critic (35)–(43): features, gradients, one update by hand, optimisers, Riccati init."""

import math
from dataclasses import replace

import numpy as np
import pytest

from swarm_common.model import lambda_matrix
from swarm_ctl.core import learning as L

T = 0.005
P = L.LearnerParams(normalized=False, features="global", optimizer="sgd")


def test_features_and_value_by_hand():
    z = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(L.phi_c(z), [[1, 4, 9, 2, 3, 6]])
    w = np.array([[1.0, 0.5, 0.25, 2.0, -1.0, 0.1]])
    assert L.value(w, z)[0] == pytest.approx(1 + 2 + 2.25 + 4 - 3 + 0.6)
    wa = np.arange(6.0).reshape(1, 3, 2)
    np.testing.assert_array_equal(L.actor(wa, z), [[0 + 2 * 2 + 3 * 4, 1 + 2 * 3 + 3 * 5]])


def test_body_features_rotate_by_minus_heading():
    e = np.array([[1.0, 0.0, 0.4]])
    z = L.features(e, np.array([math.pi / 2]), "body")
    np.testing.assert_allclose(z, [[0.0, -1.0, 0.4]], atol=1e-15)  # east error is to the right


def num_grad(f, x, h=1e-6):
    g = np.zeros_like(x)
    for i in range(x.size):
        d = np.zeros_like(x)
        d.flat[i] = h
        g.flat[i] = (f(x + d) - f(x - d)) / (2 * h)
    return g


@pytest.mark.parametrize("kind", ["global", "body"])
def test_critic_gradient_matches_finite_differences(kind):
    rng = np.random.default_rng(1)
    w = rng.normal(size=(1, 6))
    e = rng.normal(size=(1, 3))
    th = np.array([0.8])
    ge = L.critic_grad_e(w, L.features(e, th, kind), th, kind)
    fd = num_grad(lambda x: L.value(w, L.features(x, th, kind))[0], e)
    np.testing.assert_allclose(ge, fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("kind", ["global", "body"])
def test_optimal_command_is_eq_33(kind):
    rng = np.random.default_rng(2)
    w = rng.normal(size=(2, 6))
    e_next = rng.normal(size=(2, 3))
    th_next, th = np.array([0.3, -2.0]), np.array([0.25, -1.9])
    gain = np.array([2.0, 1.0])
    r = np.array([[2.0, 0.3], [0.3, 1.0]])
    p = replace(P, features=kind, r_ii=r)
    u = L.optimal_command(w, L.features(e_next, th_next, kind), th_next, th, gain, p, T)
    grad = L.critic_grad_e(w, L.features(e_next, th_next, kind), th_next, kind)
    for i in range(2):
        want = -(p.mu * T / 2) * gain[i] * np.linalg.inv(r) @ lambda_matrix(th[i]).T @ grad[i]
        np.testing.assert_allclose(u[i], want, rtol=1e-12, atol=1e-15)


def test_one_sgd_update_by_hand():
    wc = np.array([[1.0, 2.0, 0.5, 0.0, 0.1, -0.2]])
    wa = np.array([[[0.1, 0.0], [0.0, 0.2], [-0.3, 0.4]]])
    s = L.init_learner(wc, wa)
    zp = np.array([[0.5, -1.0, 0.2]])
    z = np.array([[0.4, -0.9, 0.1]])
    thp, th = np.array([0.1]), np.array([0.12])
    cost = np.array([1.7])
    gain = np.array([2.0])
    new, info = L.update(s, zp, z, thp, th, cost, gain, P, T)
    fp = np.array([0.25, 1.0, 0.04, -0.5, 0.1, -0.2])
    fz = np.array([0.16, 0.81, 0.01, -0.36, 0.04, -0.09])
    ec = wc[0] @ fp - (1.7 + 0.99 * (wc[0] @ fz))
    np.testing.assert_allclose(info.e_c, [ec], rtol=1e-14)
    np.testing.assert_allclose(new.w_c[0], wc[0] - 0.1 * ec * fp, rtol=1e-14)
    # actor target from the critic's gradient at z(k+1) (global features: z = e)
    w = wc[0]
    gz = np.array([
        2 * w[0] * z[0, 0] + w[3] * z[0, 1] + w[4] * z[0, 2],
        2 * w[1] * z[0, 1] + w[3] * z[0, 0] + w[5] * z[0, 2],
        2 * w[2] * z[0, 2] + w[4] * z[0, 0] + w[5] * z[0, 1],
    ])  # fmt: skip
    lt = np.array([math.cos(0.1) * gz[0] + math.sin(0.1) * gz[1], gz[2]])
    ustar = -(0.99 * T / 2) * 2.0 * lt
    np.testing.assert_allclose(info.u_star[0], ustar, rtol=1e-13)
    ea = wa[0].T @ zp[0] - ustar
    np.testing.assert_allclose(new.w_a[0], wa[0] - 0.1 * np.outer(zp[0], ea), rtol=1e-13)


def test_normalised_gradient_divides_by_one_plus_feature_norm():
    s = L.init_learner(np.ones((1, 6)), np.ones((1, 3, 2)))
    zp = np.array([[3.0, -2.0, 1.0]])
    args = (zp, zp * 0.9, np.zeros(1), np.zeros(1), np.ones(1), np.ones(1))
    raw, _ = L.update(s, *args, P, T)
    nrm, _ = L.update(s, *args, replace(P, normalized=True), T)
    f = L.phi_c(zp)[0]
    np.testing.assert_allclose((1 - nrm.w_c[0]) * (1 + f @ f), 1 - raw.w_c[0], rtol=1e-12)
    np.testing.assert_allclose((1 - nrm.w_a[0]) * (1 + zp[0] @ zp[0]), 1 - raw.w_a[0], rtol=1e-12)


def test_optimisers_two_steps():
    """sgd: −ρg; paper: −ρ(g_k + g_{k−1}); heavy ball: m = βm + g, −ρm."""
    zp1 = np.array([[1.0, 0.5, -0.5]])
    zp2 = np.array([[0.7, 0.2, -0.1]])
    args1 = (zp1, zp2, np.zeros(1), np.zeros(1), np.ones(1), np.ones(1))
    args2 = (zp2, zp2 * 0.5, np.zeros(1), np.zeros(1), np.ones(1), np.ones(1))
    s0 = L.init_learner(np.full((1, 6), 0.3), np.full((1, 3, 2), 0.1))

    def grads(s, args):  # raw gradients at s, by the sgd update with ρ = 1
        q = replace(P, rho_critic=1.0, rho_actor=1.0)
        n, _ = L.update(s, *args, q, T)
        return s.w_c - n.w_c, s.w_a - n.w_a

    g1 = grads(s0, args1)
    for opt in L.OPTIMIZERS:
        p = replace(P, optimizer=opt, momentum_beta=0.5)
        s1, _ = L.update(s0, *args1, p, T)
        np.testing.assert_allclose(s1.w_c, s0.w_c - 0.1 * g1[0], rtol=1e-13)
        g2 = grads(s1, args2)
        s2, _ = L.update(s1, *args2, p, T)
        if opt == "sgd":
            want = s1.w_c - 0.1 * g2[0]
        elif opt == "paper_momentum":
            want = s1.w_c - 0.1 * (g2[0] + g1[0])
        else:
            want = s1.w_c - 0.1 * (0.5 * g1[0] + g2[0])
        np.testing.assert_allclose(s2.w_c, want, rtol=1e-12)


def test_riccati_init_solves_the_discounted_riccati_equation():
    p = replace(P, features="body")
    v0, w0, c = 0.5, 0.05, 2.0
    wc, wa = L.riccati_init(np.array([c]), v0, w0, np.array([0.0]), p, T)
    w = wc[0]
    pm = np.array(
        [[w[0], w[3] / 2, w[4] / 2], [w[3] / 2, w[1], w[5] / 2], [w[4] / 2, w[5] / 2, w[2]]]
    )
    a = np.eye(3) + T * np.array([[0, w0, 0], [-w0, 0, v0], [0, 0, 0]])
    b = c * T * np.array([[1.0, 0], [0, 0], [0, 1]])
    mu, s, r = p.mu, np.eye(3), np.eye(2)
    rhs = (
        s
        + mu * a.T @ pm @ a
        - mu**2 * a.T @ pm @ b @ np.linalg.solve(r + mu * b.T @ pm @ b, b.T @ pm @ a)
    )
    np.testing.assert_allclose(pm, rhs, rtol=1e-8)
    k = mu * np.linalg.solve(r + mu * b.T @ pm @ b, b.T @ pm @ a)
    np.testing.assert_allclose(wa[0], -k.T, rtol=1e-12)
    # the closed loop of the linearised problem is stable
    assert max(abs(np.linalg.eigvals(a - b @ k))) < 1.0
    # global features: the same quadratic, expressed in the world frame at heading θ0
    wg, _ = L.riccati_init(np.array([c]), v0, w0, np.array([0.7]), replace(p, features="global"), T)
    e = np.array([[0.3, -0.4, 0.2]])
    np.testing.assert_allclose(
        L.value(wg, e), L.value(wc, L.features(e, np.array([0.7]), "body")), rtol=1e-12
    )


# ------------------------------------------------------------- initial policies and learning

PB = replace(P, features="body")
V0, W0 = 0.5, 0.05


def model(c=2.0):
    return L.linear_model(c, V0, W0, T)


def test_own_value_is_the_exact_value_of_the_scaled_actor():
    """Lyapunov: P_K = S + KᵀRK + μ(A−BK)ᵀP_K(A−BK); at K* it is P*; it grows as K leaves K*."""
    a, b = model()
    pstar, kstar = L.riccati(a, b, PB)
    for scale in (0.0, 0.3, 1.0, 3.0):
        k = scale * kstar
        pk = L.policy_value(a, b, k, PB)
        ac = a - b @ k
        rhs = np.eye(3) + k.T @ k + PB.mu * ac.T @ pk @ ac
        np.testing.assert_allclose(pk, rhs, rtol=1e-9, atol=1e-9)
        wc, wa = L.initial_policy("own_value", np.array([2.0]), V0, W0, np.zeros(1), PB, T, scale)
        np.testing.assert_allclose(L.wc_to_p(wc[0]), pk, rtol=1e-12)
        np.testing.assert_allclose(wa[0], -k.T, rtol=1e-12)
        gap = np.linalg.eigvalsh(pk - pstar).min()
        assert gap >= -1e-8 * np.abs(pstar).max()  # P* is the least value
        if scale != 1.0:
            assert np.linalg.eigvalsh(pk - pstar).max() > 1e-3
    with pytest.raises(ValueError, match="not admissible"):
        L.policy_value(a, b, 1e4 * kstar, PB)


def test_policy_report_distance_and_excess_cost():
    g = np.array([2.0, 1.0])
    wc, wa = L.riccati_init(g, V0, W0, np.zeros(2), PB, T)
    r = L.policy_report(wc, wa, g, V0, W0, np.zeros(2), PB, T)
    np.testing.assert_allclose([r.actor_dist, r.critic_dist, r.excess_cost], 0.0, atol=1e-9)
    wc3, wa3 = L.initial_policy("own_value", g, V0, W0, np.zeros(2), PB, T, 0.3)
    r3 = L.policy_report(wc3, wa3, g, V0, W0, np.zeros(2), PB, T)
    np.testing.assert_allclose(r3.actor_dist, 0.7, rtol=1e-12)
    a, b = model(2.0)
    pstar, _ = L.riccati(a, b, PB)
    pk = L.wc_to_p(wc3[0])
    want = max(np.linalg.eigvals(np.linalg.solve(pstar, pk)).real) - 1.0
    assert r3.excess_cost[0] == pytest.approx(want, rel=1e-9) and want > 0.1
    rb = L.policy_report(wc, -1e4 * wa, g, V0, W0, np.zeros(2), PB, T)  # destabilising actor
    assert np.isinf(rb.excess_cost).all()


def test_greedy_actor_of_the_riccati_critic_is_the_riccati_actor():
    """Policy improvement in closed form (A ≈ I) lands on K* to O(T v0)."""
    g = np.array([2.0, 1.0])
    wc, wa = L.riccati_init(g, V0, W0, np.zeros(2), PB, T)
    np.testing.assert_allclose(L.greedy_actor(wc, g, PB, T), wa, atol=1e-3 * np.abs(wa).max())


def linear_transitions(rng, k, n, c=2.0):
    """Random states of the linearised closed loop z' = (A − BK) z: fully exciting data."""
    a, b = model(c)
    z = rng.normal(size=(n, 3))
    return z, z @ (a - b @ k).T


def test_lstd_evaluates_the_flown_policy_exactly_on_the_linear_model():
    """Policy evaluation converges: from a critic at half the value, one window of exciting
    transitions of the linearised loop gives P_K (to 1e-6)."""
    a, b = model()
    _, kstar = L.riccati(a, b, PB)
    k = 0.3 * kstar
    pk = L.policy_value(a, b, k, PB)
    p = replace(PB, critic="lstd", lstd_window=50, lstd_reg=0.0)
    s = L.init_learner(0.5 * L.p_to_wc(pk)[None], -k.T[None])
    rng = np.random.default_rng(3)
    for _ in range(50):
        z0, z1 = linear_transitions(rng, k, 1)
        u = z0 @ (-k.T)
        cost = (z0 * z0).sum(axis=1) + (u * u).sum(axis=1)
        s, _ = L.update(s, z0, z1, np.zeros(1), np.zeros(1), cost, np.array([2.0]), p, T)
    np.testing.assert_allclose(L.wc_to_p(s.w_c[0]), pk, rtol=1e-6)
    assert s.ln[0] == 0  # the window closed and restarted


def test_scaled_td_critic_moves_to_the_flown_policys_value():
    """The scale-invariant TD step (critic_eps ≪ ‖φ‖²) converges toward P_K; with the
    paper's normalisation 1 + ‖φ‖² on small errors it barely moves (negative control)."""
    a, b = model()
    _, kstar = L.riccati(a, b, PB)
    k = 0.3 * kstar
    wk = L.p_to_wc(L.policy_value(a, b, k, PB))

    def dist_after(eps, steps=3000):
        p = replace(PB, normalized=True, critic_eps=eps, rho_critic=0.5, rho_actor=0.0)
        s = L.init_learner(0.5 * wk[None], -k.T[None])
        rng = np.random.default_rng(5)
        for _ in range(steps):
            z0, z1 = linear_transitions(rng, k, 1)
            z0, z1 = 0.05 * z0, 0.05 * z1  # errors of a few cm, as late in a run
            u = z0 @ (-k.T)
            cost = (z0 * z0).sum(axis=1) + (u * u).sum(axis=1)
            s, _ = L.update(s, z0, z1, np.zeros(1), np.zeros(1), cost, np.array([2.0]), p, T)
        return np.linalg.norm(s.w_c[0] - wk) / np.linalg.norm(wk)

    scaled, paper = dist_after(1e-8), dist_after(1.0)
    assert scaled < 0.5 * 0.5  # at least halved the initial 50 % error
    assert paper > 0.45  # the paper's normalisation: almost no step at these errors


def probed_run(w_c, w_a, p, steps, c=2.0, probe=0.3, noise=0.0, seed=7):
    """A single run of the linearised loop z' = A z + B (actor + probe) + noise driven by
    update(): the actor flown is the learner's own, the probe white. Returns the learner."""
    a, b = model(c)
    rng = np.random.default_rng(seed)
    s = L.init_learner(w_c[None], w_a[None])
    z = np.array([[1.0, -0.5, 0.3]])
    g = np.array([c])
    for _ in range(steps):
        du = L.actor(s.w_a, z) + probe * rng.normal(size=(1, 2))
        z1 = z @ a.T + du @ b.T + noise * rng.normal(size=(1, 3))
        cost = (z * z).sum(axis=1) + (du * du).sum(axis=1)
        s, _ = L.update(s, z, z1, np.zeros(1), np.zeros(1), cost, g, p, T, du_prev=du)
        z = z1
        if np.abs(z).max() > 5:  # keep the errors of a run's size
            z = z / np.abs(z).max()
    return s


def test_offpolicy_lstd_evaluates_the_actor_not_actor_plus_probe():
    """With a strong probe and process noise, LSTD with the off-policy correction (through
    the input model) finds P_K of the actor within 5 %; without it, the estimate is that of
    "actor + probe" (and has no constant for the probe's cost) and misses (negative control)."""
    a, b = model()
    _, kstar = L.riccati(a, b, PB)
    k = 0.3 * kstar
    pk = L.policy_value(a, b, k, PB)
    base = replace(PB, critic="lstd", lstd_window=4000, lstd_reg=0.0, lstd_eps=1e-2, rho_actor=0.0)

    def err(offpolicy):
        p = replace(base, lstd_offpolicy=offpolicy)
        s = probed_run(0.5 * L.p_to_wc(pk), -k.T, p, 4000, noise=1e-4)
        return np.linalg.norm(L.wc_to_p(s.w_c[0]) - pk) / np.linalg.norm(pk)

    assert err(True) < 0.05  # measured 0.022
    assert err(False) > 0.5  # measured 0.90


def test_hewer_policy_iteration_reaches_riccati_from_zero():
    """Hewer/Kleinman policy iteration from zero weights with probing: windowed off-policy
    evaluation, then the greedy actor; a few windows later actor and critic are within 2 % of
    the Riccati weights (the linear model, so this is the method, not the swarm)."""
    a, b = model()
    pstar, kstar = L.riccati(a, b, PB)
    p = replace(PB, critic="lstd", actor="hewer", lstd_window=1000, lstd_reg=1e-6,
                lstd_eps=1e-2, lstd_offpolicy=True, mu=PB.mu)  # fmt: skip
    s = probed_run(np.zeros(6), np.zeros((3, 2)), p, 8000, probe=0.3, noise=1e-4)
    assert np.linalg.norm(L.wc_to_p(s.w_c[0]) - pstar) / np.linalg.norm(pstar) < 0.02
    assert np.linalg.norm(-s.w_a[0].T - kstar) / np.linalg.norm(kstar) < 0.02
