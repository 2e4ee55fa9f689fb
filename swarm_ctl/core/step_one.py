"""``controller.step`` for a batch of one, in Python floats: the agent process's fast path.

An agent steps a batch of one 200 times a second; numpy's per-call overhead (~0.5–1 µs per
ufunc, a few µs per einsum, matmul or dataclass) made that step cost ~150 µs for ~300
floating-point operations. This module evaluates the same law for N = 1 with Python floats,
in the same order of operations as the batched code in ``controller.py``, ``consensus.py``,
``learning/`` and ``observer.py``, so the numbers are bit-identical (IEEE double: +, −, ×,
÷ and √ are correctly rounded, so the same operations in the same order give the same bits):

- sums over a batch row are left folds (numpy's ``sum`` over < 8 contiguous elements is one;
  ``einsum`` accumulates from 0.0 in index order);
- elementwise products and sums of the batch (e.g. the critic gradient,
  ``learning.critic_grad_z``) are the same products and sums in floats: a ufunc rounds each
  element as Python does, and two ufuncs are never fused;
- the transcendental and BLAS-backed parts (cos/sin, the observer gains' ``**``, the probe's
  ``@``) are computed by numpy itself, on the same kinds of arrays, so that its SIMD/BLAS
  kernels (which may use FMA or their own polynomials) give the same bits as in the batch.
  The batch code itself is row-independent (no BLAS call whose bits depend on the batch
  size), so an agent's numbers are the same in a batch of one, in a process's batch of K and
  in the reference's batch of all.

It covers the configurations the agents fly (every observer, with or without the velocity-loop
model of docs/multicopter.md, whose observer-only ticks and amendments run the batch code;
gradient critic; gradient or greedy actor; any optimiser; "actor" or "critic" applied; any
feed-forward; probing; limits; float32 commands) with diagonal cost weights and ≤ 7 in-neighbours. Anything else — and any
tick that is not ordinary (the agent holds or held, the numerical guard fires, a value is not
finite) — returns None and ``controller.step`` runs the batch code instead, so rare paths have
one implementation only. The parity is pinned by ``tests/core/test_step_one.py`` (every preset,
random inputs, exact equality) and end to end by the launched-vs-simulate parity tests.

The float helpers (``make``, the one-agent forms of the quadratic cost, the critic gradient
and the greedy actor) are in ``step_one_floats``; the observer-only tick and the amendment of
one row (``observe_row``, ``amend_row``) in ``step_one_rows``, importable from here.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_common.model import wrap_angle
from swarm_ctl.core import learning, observer
from swarm_ctl.core.probe import probe_signal
from swarm_ctl.core.step_one_floats import grad_z as _grad_z
from swarm_ctl.core.step_one_floats import greedy as _greedy
from swarm_ctl.core.step_one_floats import make as _make
from swarm_ctl.core.step_one_floats import quad as _quad
from swarm_ctl.core.step_one_plan import KNOWN_CONTROLLER as KNOWN_CONTROLLER
from swarm_ctl.core.step_one_plan import KNOWN_LEARNER as KNOWN_LEARNER
from swarm_ctl.core.step_one_plan import KNOWN_OBSERVER as KNOWN_OBSERVER
from swarm_ctl.core.step_one_plan import plan_for
from swarm_ctl.core.step_one_plan import supported as supported
from swarm_ctl.core.step_one_rows import amend_row as amend_row
from swarm_ctl.core.step_one_rows import observe_row as observe_row
from swarm_ctl.core.types import ControllerState, Output

_MAX_K = 7  # numpy sums fewer than 8 contiguous elements as a left fold

_FALSE = np.zeros(1, dtype=bool)
_FALSE.flags.writeable = False
# the state's used_prev (controller.used_mask) for each mask of up to _MAX_K neighbours
_USED = tuple(np.array([m], dtype=np.int64) for m in range(1 << _MAX_K))
for _u in _USED:
    _u.flags.writeable = False


def step_one(st, inp, p):
    """Tick k for a batch of one, or None when the batch code must run (module docstring)."""
    pl = plan_for(p)
    if not pl.ok:
        return None
    if inp.hold is not None and bool(inp.hold[0]):
        return None
    if st.held_prev is not None and bool(st.held_prev[0]):
        return None
    nw = inp.nbr_weight[0].tolist()
    kk = len(nw)
    if kk > _MAX_K:
        return None
    gain = nw[0] if kk else 0.0
    for w in nw[1:]:
        gain = gain + w
    if not gain > 0.0:  # no usable neighbour: the agent holds
        return None
    lp, op = p.learner, pl.op
    dt = p.dt_s
    px, py, pth = inp.pose[0].tolist()
    npose = inp.nbr_pose[0].tolist()
    nu = inp.nbr_u[0].tolist()

    # consensus error (7): einsum of w_k (X − X_k), θ difference wrapped
    e0 = e1 = e2 = 0.0
    for w, (qx, qy, qt) in zip(nw, npose, strict=True):
        e0 = e0 + w * (px - qx)
        e1 = e1 + w * (py - qy)
        e2 = e2 + w * wrap_angle(pth - qt)

    obs = st.obs
    otp = obs.theta_prev[0].tolist()
    hp = st.has_prev
    has_prev = hp if hp is True or hp is False else bool(np.asarray(hp).reshape(-1)[0])
    tprev = st.theta_prev[0].tolist()
    used = 0  # controller.used_mask: the in-neighbours in use
    for j, w in enumerate(nw):
        if w > 0.0:
            used |= 1 << j
    up = st.used_prev
    # the same in-neighbours in use as at k−1 (controller.step_batch's rule)
    learn = (
        p.learn
        and has_prev
        and gain == st.gain_prev[0].tolist()
        and (up is None or used == up[0].tolist())
    )
    ang = np.array([pth, otp, tprev - pth if lp.features == "body" else tprev])
    cs, sn = np.cos(ang).tolist(), np.sin(ang).tolist()
    c, s = cs[0], sn[0]

    if lp.features == "body":
        z0 = c * e0 + s * e1
        z1 = -s * e0 + c * e1
    else:
        z0, z1 = e0, e1
    z2 = e2
    f = [z0 * z0, z1 * z1, z2 * z2, z0 * z1, z0 * z2, z1 * z2]

    if p.feedforward == "neighbours":
        u0 = u1 = 0.0
        for w, (a, b) in zip(nw, nu, strict=True):
            u0 = u0 + w * a
            u1 = u1 + w * b
        uff = [u0 / gain, u1 / gain]
    elif p.feedforward == "leader":
        uff = list(pl.lead)
    else:
        uff = [0.0, 0.0]

    lr = st.learner
    wc = lr.w_c[0].tolist()
    wa = lr.w_a[0].tolist()  # 3 × 2
    mc = lr.m_c[0].tolist()
    ma = lr.m_a[0].tolist()
    if learn:
        ep = st.e_prev[0].tolist()
        dup = st.du_prev[0].tolist()
        ufp = st.uff_prev[0].tolist()
        fol = inp.nbr_follower[0].tolist()
        # C_i(k−1) of (30) (consensus.stage_cost), inputs relative to u_ff(k−1)
        cost = _quad(ep, pl.s_d) + _quad(dup, pl.r_d)
        cj_sum = None
        for (a, b), isf in zip(nu, fol, strict=True):
            cj = _quad([a - ufp[0], b - ufp[1]], pl.rij_d) * (1.0 if isf else 0.0)
            cj_sum = cj if cj_sum is None else cj_sum + cj
        cost = cost + (cj_sum if cj_sum is not None else 0.0)

        # learning.update
        zp = st.z_prev[0].tolist()
        fp = st.f_prev[0].tolist()
        j_prev = (
            wc[0] * fp[0] + wc[1] * fp[1] + wc[2] * fp[2] + wc[3] * fp[3] + wc[4] * fp[4]
        ) + wc[5] * fp[5]
        j_next = (wc[0] * f[0] + wc[1] * f[1] + wc[2] * f[2] + wc[3] * f[3] + wc[4] * f[4]) + wc[
            5
        ] * f[5]
        e_c = j_prev - (cost + lp.mu * j_next)
        g_c = [e_c * x for x in fp]
        gprev = st.gain_prev[0].tolist()
        gz = _grad_z(wc, z0, z1, z2)
        ca, sa = cs[2], sn[2]
        lt0 = ca * gz[0] + sa * gz[1]
        lt1 = gz[2]
        kst = pl.kstar * gprev
        us0 = kst * (lt0 * pl.rinv_d[0])
        us1 = kst * (lt1 * pl.rinv_d[1])
        a0 = zp[0] * wa[0][0] + zp[1] * wa[1][0] + zp[2] * wa[2][0]
        a1 = zp[0] * wa[0][1] + zp[1] * wa[1][1] + zp[2] * wa[2][1]
        ea0, ea1 = a0 - us0, a1 - us1
        g_a = [[zp[0] * ea0, zp[0] * ea1], [zp[1] * ea0, zp[1] * ea1], [zp[2] * ea0, zp[2] * ea1]]
        if lp.normalized:
            nf = fp[0] * fp[0] + fp[1] * fp[1] + fp[2] * fp[2] + fp[3] * fp[3] + fp[4] * fp[4]
            dc = lp.critic_eps + (nf + fp[5] * fp[5])
            da = lp.actor_eps + (zp[0] * zp[0] + zp[1] * zp[1] + zp[2] * zp[2])
            g_c = [x / dc for x in g_c]
            g_a = [[x / da, y / da] for x, y in g_a]
        rc, ra = lp.rho_critic, lp.rho_actor
        if lp.optimizer == "sgd":
            nwc = [w - rc * g for w, g in zip(wc, g_c, strict=True)]
            nwa = [[w[0] - ra * g[0], w[1] - ra * g[1]] for w, g in zip(wa, g_a, strict=True)]
            nmc, nma = None, None
        elif lp.optimizer == "paper_momentum":
            nwc = [w - rc * (g + m) for w, g, m in zip(wc, g_c, mc, strict=True)]
            nwa = [
                [w[0] - ra * (g[0] + m[0]), w[1] - ra * (g[1] + m[1])]
                for w, g, m in zip(wa, g_a, ma, strict=True)
            ]
            nmc, nma = g_c, g_a
        else:  # heavy_ball
            bt = lp.momentum_beta
            nmc = [bt * m + g for m, g in zip(mc, g_c, strict=True)]
            nma = [[bt * m[0] + g[0], bt * m[1] + g[1]] for m, g in zip(ma, g_a, strict=True)]
            nwc = [w - rc * m for w, m in zip(wc, nmc, strict=True)]
            nwa = [[w[0] - ra * m[0], w[1] - ra * m[1]] for w, m in zip(wa, nma, strict=True)]
        if lp.actor == "greedy":
            ga = _greedy(nwc, gprev, lp.mu, dt, pl.r_ii)
            nwa = [
                [w[0] - ra * (w[0] - g[0]), w[1] - ra * (w[1] - g[1])]
                for w, g in zip(wa, ga, strict=True)
            ]
            nma = None
        wc, wa = nwc, nwa
    learner = lr  # replaced below by views of the new weights when learning

    # the command: _learned_command
    if p.applied == "actor":
        ul0 = z0 * wa[0][0] + z1 * wa[1][0] + z2 * wa[2][0]
        ul1 = z0 * wa[0][1] + z1 * wa[1][1] + z2 * wa[2][1]
    else:  # "critic": optimal_command with θ(k) for both angles (body: cos 0 = 1, sin 0 = 0)
        gz = _grad_z(wc, z0, z1, z2)
        ca, sa = (1.0, 0.0) if lp.features == "body" else (c, s)
        lt0 = ca * gz[0] + sa * gz[1]
        kst = pl.kstar * gain
        ul0 = kst * (lt0 * pl.rinv_d[0])
        ul1 = kst * (gz[2] * pl.rinv_d[1])
    wcn = wc[0] * wc[0] + wc[1] * wc[1] + wc[2] * wc[2] + wc[3] * wc[3] + wc[4] * wc[4]
    wcn = wcn + wc[5] * wc[5]
    a0, a1, a2 = wa
    wan = a0[0] * a0[0] + a0[1] * a0[1] + a1[0] * a1[0] + a1[1] * a1[1] + a2[0] * a2[0]
    wan = wan + a2[1] * a2[1]
    wc_norm, wa_norm = math.sqrt(wcn), math.sqrt(wan)
    if p.guard and not (
        wc_norm <= p.guard_weight_max
        and wa_norm <= p.guard_weight_max
        and abs(ul0) <= p.guard_command_max
        and abs(ul1) <= p.guard_command_max
    ):
        return None  # the guard fires (or something is not finite): the batch code handles it
    if pl.probe:
        pr = probe_signal(st.k * dt, st.probe_cs, p.probe_amplitude, p.probe_decay_s)
        pr0, pr1 = pr[0].tolist()
        du0, du1 = ul0 + pr0, ul1 + pr1
    else:
        du0, du1 = ul0, ul1
    un0, un1 = uff[0] + du0, uff[1] + du1

    # observer.correct
    xh = obs.x_hat[0].tolist()
    xi0, xi1, xi2 = px - xh[0], py - xh[1], wrap_angle(pth - xh[2])
    if op.scheme == "explicit":
        xs0, xs1, xs2 = obs.xi_prev[0].tolist()
    else:
        xs0, xs1, xs2 = xi0, xi1, xi2
    r = math.sqrt(xs0 * xs0 + xs1 * xs1 + xs2 * xs2)
    g = observer.gain(np.array([r]), op.eta, op.lam, op.chi, op.inner_gain).tolist()[0]
    co, so = cs[1], sn[1]
    dh = obs.d_hat[0].tolist()
    k_d = pl.dz * g
    model = pl.model
    if model == 2:  # observer.correct, multicopter model: D̂ in three world channels
        dwp = [0.0, 0.0, 0.0] if obs.d_world is None else obs.d_world[0].tolist()
        dw0, dw1, dw2 = dwp[0] + k_d * xs0, dwp[1] + k_d * xs1, dwp[2] + k_d * xs2
        dh0, dh1 = dw0 * c + dw1 * s, dw2
        dlat = dw1 * c - dw0 * s
    else:
        lt0 = xs0 * co + xs1 * so
        dh0 = dh[0] + k_d * lt0
        dh1 = dh[1] + k_d * xs2
    if p.guard and not (math.isfinite(dh0) and math.isfinite(dh1)):
        return None
    # observer.compensation: d̂, or with the model its lead through the lag
    if model == 0:
        cp0, cp1 = dh0, dh1
    elif model == 1:
        kl = pl.k_lead
        cp0, cp1 = dh0 + kl * (dh0 - dh[0]), dh1 + kl * (dh1 - dh[1])
    else:
        kl = pl.k_lead
        ld0, ld1 = dw0 + kl * (dw0 - dwp[0]), dw1 + kl * (dw1 - dwp[1])
        cp0, cp1 = ld0 * c + ld1 * s, dw2
        clat = ld1 * c - ld0 * s
    if p.compensate:
        ua0, ua1 = un0 - cp0, un1 - cp1
    else:
        ua0, ua1 = un0, un1
    if pl.clip:
        ua0 = min(max(ua0, pl.u_lo[0]), pl.u_hi[0])
        ua1 = min(max(ua1, pl.u_lo[1]), pl.u_hi[1])
    if p.command_float32:
        b = pl.f32
        b[0] = ua0
        b[1] = ua1
        ua0, ua1 = b.tolist()
    if model == 2:  # controller.lateral_command
        ulat = -clat if p.compensate else 0.0
        if pl.u_hi[0] != math.inf:
            ulat = min(max(ulat, pl.u_lo[0]), pl.u_hi[0])
        if p.command_float32:
            b = pl.f32
            b[0] = ulat
            ulat = b.tolist()[0]

    # observer.predict
    ri = math.sqrt(xi0 * xi0 + xi1 * xi1 + xi2 * xi2)
    h = observer.gain(np.array([ri]), op.gamma, op.varsigma, op.beta, op.inner_gain).tolist()[0]
    k_x = pl.da * h
    if model == 0:
        v0, v1 = ua0 + dh0, ua1 + dh1
        nx0 = xh[0] + dt * (v0 * c) + k_x * xi0
        nx1 = xh[1] + dt * (v0 * s) + k_x * xi1
        nx2 = xh[2] + dt * v1 + k_x * xi2
    else:
        ub = [0.0, 0.0] if obs.u_bar is None else obs.u_bar[0].tolist()
        a_m = pl.a_m
        if model == 1:
            ub0, ub1 = ub[0] + a_m * (ua0 - ub[0]), ub[1] + a_m * (ua1 - ub[1])
            r0, r1, r2 = ub0 * c, ub0 * s, ub1
            q0, q1, q2 = dh0 * c, dh0 * s, dh1
        else:
            t0, t1 = ua0 * c - ulat * s, ua0 * s + ulat * c
            ub0, ub1 = ub[0] + a_m * (t0 - ub[0]), ub[1] + a_m * (t1 - ub[1])
            r0, r1, r2 = ub0, ub1, ua1
            q0, q1, q2 = dw0, dw1, dw2
        nx0 = xh[0] + dt * (r0 + q0) + k_x * xi0
        nx1 = xh[1] + dt * (r1 + q1) + k_x * xi1
        nx2 = xh[2] + dt * (r2 + q2) + k_x * xi2
    if not all(map(math.isfinite, (nx0, nx1, nx2, un0, un1, ua0, ua1))):
        return None

    j_hat = wc[0] * f[0] + wc[1] * f[1] + wc[2] * f[2] + wc[3] * f[3] + wc[4] * f[4] + wc[5] * f[5]
    # every new array is a read-only view of one buffer (one allocation instead of ~20)
    v = [dh0, dh1, xi0, xi1, xi2, e0, e1, e2, du0, du1, uff[0], uff[1], pth, nx0, nx1, nx2]
    v += (gain, z0, z1, z2, *f, ua0, ua1, un0, un1, j_hat, wc_norm, wa_norm)
    if learn:
        v += wc
        v += (*wa[0], *wa[1], *wa[2])
        if nmc is not None:
            v += nmc
        if nma is not None:
            v += (*nma[0], *nma[1], *nma[2])
    buf = np.array(v)
    buf.flags.writeable = False
    if learn:
        o = 33
        new_wc = buf[None, o : o + 6]
        new_wa = buf[o + 6 : o + 12].reshape(1, 3, 2)
        o += 12
        if nmc is not None:
            new_mc, o = buf[None, o : o + 6], o + 6
        else:
            new_mc = lr.m_c
        new_ma = lr.m_a if nma is None else buf[o : o + 6].reshape(1, 3, 2)
        learner = _make(
            learning.LearnerState,
            w_c=new_wc,
            w_a=new_wa,
            m_c=new_mc,
            m_a=new_ma,
            lm=lr.lm,
            lb=lr.lb,
            ln=lr.ln,
            lg=lr.lg,
        )
    d_hat = buf[None, 0:2]
    xi = buf[None, 2:5]
    e = buf[None, 5:8]
    uffa = buf[None, 10:12]
    theta = buf[12:13]
    u_bar = d_world = d_lat = u_lateral = None
    if model:
        u_bar = np.array([[ub0, ub1]])
        if model == 2:
            d_world, d_lat = np.array([[dw0, dw1, dw2]]), np.array([dlat])
            u_lateral = np.array([ulat])
    new_obs = _make(
        observer.ObserverState,
        x_hat=buf[None, 13:16],
        d_hat=d_hat,
        theta_prev=theta,
        xi_prev=xi,
        u_bar=u_bar,
        d_world=d_world,
        d_lat=d_lat,
        a_bar=None,
    )
    new = _make(
        ControllerState,
        k=st.k + 1,
        agent_id=st.agent_id,
        gain_prev=buf[16:17],
        obs=new_obs,
        learner=learner,
        w_c0=st.w_c0,
        w_a0=st.w_a0,
        probe_cs=st.probe_cs,
        z_prev=buf[None, 17:20],
        f_prev=buf[None, 20:26],
        theta_prev=theta,
        e_prev=e,
        du_prev=buf[None, 8:10],
        uff_prev=uffa,
        has_prev=True,
        guard_count=st.guard_count,
        held_prev=_FALSE,
        used_prev=_USED[used],
    )
    out = _make(
        Output,
        u_applied=buf[None, 26:28],
        u_nominal=buf[None, 28:30],
        e=e,
        d_hat=d_hat,
        x_hat=obs.x_hat,
        j_hat=buf[30:31],
        wc_norm=buf[31:32],
        wa_norm=buf[32:33],
        guard=_FALSE,
        u_ff=uffa,
        held=_FALSE,
        u_lateral=u_lateral,
    )
    return new, out
