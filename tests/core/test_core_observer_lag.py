"""The observer on a lagged plant (observer.model_lag_s, docs/multicopter.md): separation with
the exact lag, estimation error bounds with the exact and a factor-2 mismatched lag, the
closed compensation loop under mismatch, and the paper's observers as negative controls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_common import multicopter, vehicle
from swarm_common.wind import Wind, WindSpec
from swarm_ctl.core import observer
from swarm_ctl.core.observer import ObserverParams

DT = 0.005
# the multicopter profile's gains (configs/paper-multicopter.toml): α h(0) = 20, ζ g(0) = 100
DESIGN = dict(alpha=10.172598565961326, zeta=10.12927773359105)


def fly(p: ObserverParams, lag_s: float, seconds: float, closed: bool, command=None, wind="paper"):
    """One unicycle with a velocity lag ``lag_s`` in the paper's wind (input channels), its
    observer, and either an open-loop command or (``closed``) u = command − compensation.
    Returns (t, d, d̂, ξ) over the run."""
    pose = np.array([[0.0, 0.0, 0.3]])
    plant = vehicle.initial_state(pose)
    lim = vehicle.VehicleLimits(velocity_lag_s=lag_s)
    w = Wind.build(WindSpec(kind=wind), 1, DT)
    obs = observer.init_observer(pose)
    steps = round(seconds / DT)
    d, dh, xis = np.empty((steps, 2)), np.empty((steps, 2)), np.empty((steps, 3))
    for k in range(steps):
        t = k * DT
        u_nom = (np.array([[0.5 + 0.3 * math.sin(1.3 * t), 0.05 + 0.2 * math.sin(0.7 * t)]])
                 if command is None else command(t))  # fmt: skip
        prev = obs
        obs, xi = observer.correct(obs, plant.pose, p, DT)
        comp, _ = observer.compensation(prev, obs, plant.pose, p, DT)
        u = u_nom - comp if closed else u_nom
        obs = observer.predict(obs, plant.pose, u, xi, p, DT)
        d[k], dh[k], xis[k] = w.at(k)[0], obs.d_hat[0], xi[0]
        plant = vehicle.step(plant, u, w.at(k), DT, lim)
    return np.arange(steps) * DT, d, dh, xis


def rms_after(t, d, dh, t0=10.0):
    e = np.linalg.norm(d - dh, axis=1)[t >= t0]
    return float(np.sqrt(np.mean(e * e)))


def test_with_the_exact_lag_the_residual_does_not_depend_on_the_command():
    """Separation: in still air with τ_m = τ the prediction carries the lag exactly, so the
    residual stays 0 whatever is flown; without the model the command shows up in it."""
    p = ObserverParams(model_lag_s=0.3, **DESIGN)
    for cmd in (None, lambda t: np.array([[2.0, -0.4]])):
        _, _, dh, xi = fly(p, 0.3, 5.0, False, command=cmd, wind="none")
        assert np.max(np.abs(xi)) < 1e-12 and np.max(np.abs(dh)) < 1e-12
    _, _, _, xi = fly(ObserverParams(**DESIGN), 0.3, 5.0, False, wind="none")
    assert np.max(np.abs(xi)) > 1e-3


@pytest.mark.parametrize("tau_m", [0.3, 0.6, 0.15])
def test_estimation_error_is_bounded_with_the_exact_and_a_factor_two_lag(tau_m):
    """Closed loop (u = u_nom − c) on a 0.3 s-lag unicycle in the paper's wind (d1 up to 4 m/s,
    d2 up to 3.2 rad/s, at 0.5 rad/s): the estimate tracks d within 0.3 (m/s, rad/s; RMS of
    ‖d − d̂‖ after 10 s; measured 0.25) with the exact lag and within 0.7 with either factor-2
    mismatch (0.57 slower model, 0.09 faster); the paper's observer without the model does
    not (negative control below: 14)."""
    p = ObserverParams(model_lag_s=tau_m, **DESIGN)
    t, d, dh, _ = fly(p, 0.3, 20.0, True)
    assert np.abs(d).max() > 1.0  # premise: the wind is on
    assert rms_after(t, d, dh) < (0.3 if tau_m == 0.3 else 0.7)


def test_the_papers_observer_fails_on_the_lagged_plant():
    """Negative control: the paper's INESO (no lag model, its own gains) in the same closed
    loop: compensation through the lag throws the estimate off by more than the wind itself."""
    t, d, dh, _ = fly(ObserverParams(), 0.3, 20.0, True)
    assert not np.isfinite(dh).all() or rms_after(t, d, dh) > 1.0


def test_a_lightly_damped_observer_closes_an_unstable_loop_and_the_design_does_not():
    """The compensation loop under mismatch (docs/multicopter.md §3): its characteristic
    polynomial τ s³ + (1 + τ l1) s² + (l1 + l2 τ_m) s + l2 is Hurwitz iff (1 + τ l1)(l1 +
    l2 τ_m) > τ l2. The LESO at the paper's gains (l1 1.5, l2 100; damping 0.075) with
    τ_m = 0.3 s loses that at τ* = 0.597 s: at τ = 0.9 s its estimate runs away in still air
    (stable at 0.5 s, as predicted); the design (l1² ≥ l2) is stable for every τ."""
    leso = ObserverParams(kind="leso", model_lag_s=0.3)
    design = ObserverParams(model_lag_s=0.3, **DESIGN)
    hold = lambda t: np.array([[0.5, 0.05]])  # noqa: E731
    late = slice(-200, None)
    for tau, unstable in ((0.9, True), (0.5, False)):
        _, _, dh, _ = fly(leso, tau, 30.0, True, command=hold, wind="none")
        grew = not np.isfinite(dh).all() or np.abs(dh[late]).max() > 10.0
        assert grew == unstable, (tau, np.abs(dh[late]).max())
        _, _, dh, _ = fly(design, tau, 30.0, True, command=hold, wind="none")
        assert np.abs(dh[late]).max() < 1e-6


def test_the_designs_error_map_is_stable_and_critically_damped():
    """Discrete linearised error map (small residual, the INESO's constant inner branch):
    spectral radius < 1; the continuous gains l1 = 2 ω_o, l2 = ω_o² with ω_o = 10 rad/s."""
    p = ObserverParams(**DESIGN)
    rho = max(abs(np.linalg.eigvals(observer.error_matrix(p, DT))))
    assert rho < 1.0
    e = p.effective()
    h0 = float(observer.gain(np.array([0.0]), e.gamma, e.varsigma, e.beta, e.inner_gain)[0])
    g0 = float(observer.gain(np.array([0.0]), e.eta, e.lam, e.chi, e.inner_gain)[0])
    assert e.alpha * h0 == pytest.approx(20.0) and e.zeta * g0 == pytest.approx(100.0)


def test_multicopter_model_estimates_the_wind_across_the_heading():
    """The multicopter model on the multicopter plant (0.6 s lag, a steady 3 m/s north wind
    across an east heading, drag 3 s): the estimate's world part converges to the wind's
    ground-velocity effect (τ/τ_d) w, lateral included, which the paper's channels cannot
    hold (their forward channel sees nothing of it)."""
    p = ObserverParams(model_lag_s=0.6, model_frame="multicopter", **DESIGN)
    mp = multicopter.MulticopterParams(velocity_lag_s=0.6)
    pose = np.zeros((1, 3))
    st = multicopter.initial_state(pose)
    obs = observer.init_observer(pose)
    wind = np.array([[0.0, 3.0]])
    for _ in range(round(15.0 / DT)):
        prev = obs
        obs, xi = observer.correct(obs, st.pose, p, DT)
        _, lat = observer.compensation(prev, obs, st.pose, p, DT)
        u = np.array([[0.5, 0.0]])
        obs = observer.predict(obs, st.pose, u, xi, p, DT)
        st = multicopter.step(st, multicopter.body_to_world(u[:, 0], st.pose[:, 2]), u[:, 1],
                              wind, DT, mp)  # fmt: skip
    np.testing.assert_allclose(obs.d_world[0], [0.0, 0.6 / 3.0 * 3.0, 0.0], atol=1e-3)
    assert abs(obs.d_hat[0, 0]) < 1e-3 and lat[0] == pytest.approx(0.6, abs=1e-3)


def test_the_limited_model_marks_the_ticks_its_limits_shape():
    """ArduCopter-like limits (2.5 m/s², 5 m/s³) in the multicopter model: a command the lag
    alone would follow (a small step from rest) is not shaped; a 3 m/s step is, by the jerk
    limit, until the ramp has caught up with the lag's response."""
    p = ObserverParams(model_lag_s=0.1, model_frame="multicopter", model_accel_m_s2=2.5,
                       model_jerk_m_s3=5.0, **DESIGN)  # fmt: skip
    pose = np.array([[0.0, 0.0, 0.0]])
    for step, shaped_first in ((1e-4, False), (3.0, True)):
        obs = observer.init_observer(pose)
        marks = []
        for _ in range(400):
            obs, xi = observer.correct(obs, pose, p, DT)
            obs = observer.predict(obs, pose, np.array([[step, 0.0]]), xi, p, DT)
            marks.append(bool(obs.shaped[0]))
        assert marks[0] is shaped_first
        assert not marks[-1]  # 2 s on, the ramp has reached the target
    no_limits = ObserverParams(model_lag_s=0.1, model_frame="multicopter", **DESIGN)
    obs = observer.init_observer(pose)
    obs, xi = observer.correct(obs, pose, no_limits, DT)
    assert observer.predict(obs, pose, np.array([[3.0, 0.0]]), xi, no_limits, DT).shaped is None
