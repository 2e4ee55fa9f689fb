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
