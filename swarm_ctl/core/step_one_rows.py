"""``controller.observe`` and ``controller.amend_command`` of one row of a batch, in Python
floats: the fast path of an observer-only tick and of a command amendment, bit-identical to
the batch code (the observer part of ``step_one``; pinned by ``tests/core/test_step_one.py``).
"""

from __future__ import annotations

import math

import numpy as np

from swarm_common.model import wrap_angle
from swarm_ctl.core import observer
from swarm_ctl.core.step_one_floats import make as _make
from swarm_ctl.core.step_one_plan import plan_for


def observe_row(st, row: int, pose: np.ndarray, u: np.ndarray, p):
    """``controller.observe`` of one row of a batch (pose (1, 3), u (1, 2)), in floats
    (observer.correct then observer.predict, the operations of ``step_one``'s observer part);
    None where the batch code must run (a params set the fast path does not cover, a
    non-finite estimate)."""
    pl = plan_for(p)
    if not pl.ok or pl.model:  # the velocity-loop model's observer-only tick: the batch code
        return None
    op, dt, obs = pl.op, p.dt_s, st.obs
    px, py, pth = pose[0].tolist()
    xh = obs.x_hat[row].tolist()
    xi0, xi1, xi2 = px - xh[0], py - xh[1], wrap_angle(pth - xh[2])
    if op.scheme == "explicit":
        xs0, xs1, xs2 = obs.xi_prev[row].tolist()
    else:
        xs0, xs1, xs2 = xi0, xi1, xi2
    r = math.sqrt(xs0 * xs0 + xs1 * xs1 + xs2 * xs2)
    g = observer.gain(np.array([r]), op.eta, op.lam, op.chi, op.inner_gain).tolist()[0]
    ang = np.array([pth, obs.theta_prev[row]])
    (c, co), (s, so) = np.cos(ang).tolist(), np.sin(ang).tolist()
    dh = obs.d_hat[row].tolist()
    k_d = pl.dz * g
    dh0 = dh[0] + k_d * (xs0 * co + xs1 * so)
    dh1 = dh[1] + k_d * xs2
    ri = math.sqrt(xi0 * xi0 + xi1 * xi1 + xi2 * xi2)
    h = observer.gain(np.array([ri]), op.gamma, op.varsigma, op.beta, op.inner_gain).tolist()[0]
    u0, u1 = u[0].tolist()
    v0, v1 = u0 + dh0, u1 + dh1
    k_x = pl.da * h
    nx0 = xh[0] + dt * (v0 * c) + k_x * xi0
    nx1 = xh[1] + dt * (v0 * s) + k_x * xi1
    nx2 = xh[2] + dt * v1 + k_x * xi2
    if not all(map(math.isfinite, (dh0, dh1, nx0, nx1, nx2))):
        return None
    if obs.x_hat.shape[0] == 1:
        buf = np.array([nx0, nx1, nx2, dh0, dh1, pth, xi0, xi1, xi2])
        buf.flags.writeable = False
        new = _make(observer.ObserverState, x_hat=buf[None, 0:3], d_hat=buf[None, 3:5],
                    theta_prev=buf[5:6], xi_prev=buf[None, 6:9], u_bar=None, d_world=None,
                    d_lat=None, a_bar=None)  # fmt: skip
        return _with_obs(st, new)
    x_hat, d_hat = obs.x_hat.copy(), obs.d_hat.copy()
    theta_prev, xi_prev = obs.theta_prev.copy(), obs.xi_prev.copy()
    x_hat[row] = (nx0, nx1, nx2)
    d_hat[row] = (dh0, dh1)
    theta_prev[row] = pth
    xi_prev[row] = (xi0, xi1, xi2)
    new = _make(observer.ObserverState, x_hat=x_hat, d_hat=d_hat, theta_prev=theta_prev,
                xi_prev=xi_prev, u_bar=None, d_world=None, d_lat=None,
                a_bar=None)  # fmt: skip
    return _with_obs(st, new)


def amend_row(st, row: int, du: np.ndarray, p):
    """``controller.amend_command`` of one row of a batch (du (1, 2)), in floats
    (observer.amend)."""
    obs = st.obs
    d0, d1 = du[0].tolist()
    x0, x1, x2 = obs.x_hat[row].tolist()
    t = obs.theta_prev[row : row + 1]
    c, s = np.cos(t).tolist()[0], np.sin(t).tolist()[0]
    dt = p.dt_s
    new_row = (x0 + dt * (d0 * c), x1 + dt * (d0 * s), x2 + dt * d1)
    if obs.x_hat.shape[0] == 1:
        x_hat = np.array([new_row])
        x_hat.flags.writeable = False
    else:
        x_hat = obs.x_hat.copy()
        x_hat[row] = new_row
    new = _make(observer.ObserverState, x_hat=x_hat, d_hat=obs.d_hat, theta_prev=obs.theta_prev,
                xi_prev=obs.xi_prev, u_bar=obs.u_bar, d_world=obs.d_world,
                d_lat=obs.d_lat, a_bar=obs.a_bar)  # fmt: skip
    return _with_obs(st, new)


def _with_obs(st, obs):
    """``dataclasses.replace(st, obs=obs)`` without its per-field cost (``_make``)."""
    values = {f: getattr(st, f) for f in st.__dataclass_fields__}
    values["obs"] = obs
    return _make(type(st), **values)
