"""INESO (10)–(12) / LESO (48): one step by hand, stability of both schemes, convergence."""

import math
from dataclasses import replace

import numpy as np
import pytest

from swarm_common.model import unicycle_step
from swarm_common.wind import Wind, WindSpec
from swarm_ctl.core import observer as ob

PAPER = ob.ObserverParams()  # the paper's gains
T = 0.005


def test_gain_branches_by_hand():
    r = np.array([0.0, 0.25, 0.5, 2.0])
    h = ob.gain(r, 0.1, 0.5, 0.1, "gamma_minus_1")
    inner = 0.5 ** (0.1 - 1) + 0.1
    np.testing.assert_allclose(h, [inner, inner, inner, 2.0 ** (0.1 - 1) + 0.1], rtol=1e-14)
    h2 = ob.gain(r, 0.1, 0.5, 0.1, "one_minus_gamma")
    inner2 = 0.5 ** (1 - 0.1) + 0.1
    np.testing.assert_allclose(h2, [inner2, inner2, inner2, 2.0 ** (0.1 - 1) + 0.1], rtol=1e-14)
    # the sign-restored reading is continuous at the threshold, the literal one jumps
    eps = 1e-9
    above = ob.gain(np.array([0.5 + eps]), 0.1, 0.5, 0.1, "gamma_minus_1")[0]
    assert abs(above - inner) < 1e-6
    above2 = ob.gain(np.array([0.5 + eps]), 0.1, 0.5, 0.1, "one_minus_gamma")[0]
    assert abs(above2 - inner2) > 1.0


@pytest.mark.parametrize("scheme", ["explicit", "semi_implicit"])
def test_one_correct_predict_cycle_by_hand(scheme):
    p = replace(PAPER, scheme=scheme)
    x0 = np.array([[1.0, 2.0, 0.3]])
    s = ob.init_observer(x0)
    u0 = np.array([[0.5, 0.1]])
    # tick 0: residual 0, so the correction does nothing in either scheme
    s, xi = ob.correct(s, x0, p, T)
    np.testing.assert_array_equal(xi, 0.0)
    np.testing.assert_array_equal(s.d_hat, 0.0)
    s = ob.predict(s, x0, u0, xi, p, T)
    # X̂(1) = X̂(0) + T Λ(0.3) (u + 0) + 0
    c, sn = math.cos(0.3), math.sin(0.3)
    xh1 = np.array([1 + T * 0.5 * c, 2 + T * 0.5 * sn, 0.3 + T * 0.1])
    np.testing.assert_allclose(s.x_hat[0], xh1, rtol=0, atol=1e-15)
    # the vehicle actually moved with a disturbance d = (1, 2)
    x1 = x0[0] + T * np.array([(0.5 + 1) * c, (0.5 + 1) * sn, 0.1 + 2])
    s1, xi1 = ob.correct(s, x1[None], p, T)
    want_xi = x1 - xh1
    np.testing.assert_allclose(xi1[0], want_xi, atol=1e-15)
    r = np.linalg.norm(want_xi)
    assert r < p.lam  # inner branch of g
    g = p.lam ** (p.eta - 1) + p.chi
    if scheme == "explicit":
        want_d = np.zeros(2)  # uses ξ(0) = 0
    else:
        want_d = T * p.zeta * g * np.array([c * want_xi[0] + sn * want_xi[1], want_xi[2]])
    np.testing.assert_allclose(s1.d_hat[0], want_d, rtol=1e-13, atol=1e-15)
    # prediction of X̂(2) with u(1) and d̂(1)
    u1 = np.array([[0.4, -0.2]])
    s2 = ob.predict(s1, x1[None], u1, xi1, p, T)
    h = p.varsigma ** (p.gamma - 1) + p.beta
    th = x1[2]
    want_x2 = (
        xh1 * 0
        + s1.x_hat[0]
        + T
        * np.array(
            [(0.4 + want_d[0]) * math.cos(th), (0.4 + want_d[0]) * math.sin(th), -0.2 + want_d[1]]
        )
        + T * p.alpha * h * want_xi
    )
    np.testing.assert_allclose(s2.x_hat[0], want_x2, rtol=0, atol=1e-14)


def test_leso_is_ineso_with_unit_gains():
    leso = replace(PAPER, kind="leso")
    lin = replace(PAPER, gamma=1.0, eta=1.0, beta=0.0, chi=0.0)
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 3))
    s = ob.init_observer(x + 0.1 * rng.normal(size=(5, 3)))
    a, xa = ob.correct(s, x, leso, T)
    b, xb = ob.correct(s, x, lin, T)
    np.testing.assert_array_equal(a.d_hat, b.d_hat)
    np.testing.assert_array_equal(ob.predict(a, x, x[:, :2], xa, leso, T).x_hat,
                                  ob.predict(b, x, x[:, :2], xb, lin, T).x_hat)  # fmt: skip


def test_spectral_radius_explicit_unstable_semi_implicit_stable():
    """docs/paper.md §2: at the paper's gains and T the printed (explicit) scheme is unstable."""
    for theta in (0.0, 0.7, 2.0):
        rho_exp = max(
            abs(
                np.linalg.eigvals(ob.error_matrix(replace(PAPER, scheme="explicit"), T, 0.0, theta))
            )
        )
        rho_semi = max(abs(np.linalg.eigvals(ob.error_matrix(PAPER, T, 0.0, theta))))
        assert rho_exp > 1.0
        assert rho_semi < 1.0
    # the LESO is stable in both schemes at these gains
    for scheme in ob.SCHEMES:
        m = ob.error_matrix(replace(PAPER, kind="leso", scheme=scheme), T)
        assert max(abs(np.linalg.eigvals(m))) < 1.0


def run_open_loop(p: ob.ObserverParams, d_of_k, steps: int, u=(0.5, 0.05)):
    """Drive one unicycle with a known command and disturbance; return d and d̂ histories."""
    x = np.array([[0.0, 0.0, 0.2]])
    s = ob.init_observer(x)
    uu = np.array([u])
    ds, dh = [], []
    for k in range(steps):
        s, xi = ob.correct(s, x, p, T)
        d = d_of_k(k)
        ds.append(d[0])
        dh.append(s.d_hat[0].copy())
        s = ob.predict(s, x, uu, xi, p, T)
        x = unicycle_step(x, uu + d, T)
    return np.array(ds), np.array(dh)


@pytest.mark.parametrize("kind", ["ineso", "leso"])
def test_converges_to_a_constant_disturbance(kind):
    p = replace(PAPER, kind=kind)
    d, dh = run_open_loop(p, lambda k: np.array([[0.8, -0.3]]), 4000)
    assert np.max(np.abs(dh[-200:] - d[-200:])) < 1e-3


def test_tracks_the_papers_disturbance_and_the_explicit_scheme_does_not():
    wind = Wind.build(WindSpec(kind="paper"), 1, T)
    d, dh = run_open_loop(PAPER, wind.at, 12000)
    late = slice(2000, None)  # after 10 s
    err = np.linalg.norm(d - dh, axis=1)
    assert np.sqrt(np.mean(err[late] ** 2)) < 0.02
    d, dh = run_open_loop(replace(PAPER, scheme="explicit"), wind.at, 12000)
    err = np.linalg.norm(d - dh, axis=1)
    assert np.sqrt(np.mean(err[late] ** 2)) > 0.5  # the limit cycle of the printed scheme
