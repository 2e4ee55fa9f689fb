"""Numba for the control step: speed, compile and cache cost, and whether the bits stay.

An experiment, not a second implementation: ``KERNEL`` is the batch step of
``controller.step_batch`` for the configurations of the paper preset (body features,
gradient critic with paper momentum and normalisation, greedy actor, INESO observer without
a velocity-loop model, neighbours' feed-forward, probing), written once as a loop over the
batch's rows in the float order of ``step_one`` (which is pinned bit for bit to the batch).
It runs the paper's 12,000 steps in place of ``controller.step`` and compares every recorded
array with the numpy reference, so a difference is named by the first step and field where
it appears. Two variants: ``--gains numba`` (the observer gains' ``r ** (η − 1)`` in the
kernel, i.e. libm's pow) and ``--gains numpy`` (those two powers computed by numpy outside
the kernel, everything else compiled).

    python bench/bench_numba.py [--gains numba|numpy] [--cache-dir DIR]

Needs ``pip install numba`` (not a dependency of swarm-ctl). Prints the first call's cost
(compile, or load from the cache), µs per step of the kernel and of the numpy batch, the
whole loop's µs per step, and the parity verdict.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np


def build(cache: bool):
    """The compiled kernel (numba.njit, fastmath off: no FMA contraction, no reassociation)."""
    import numba

    @numba.njit(cache=cache, fastmath=False, error_model="numpy")
    def kernel(pose, nbr_pose, nbr_u, nbr_w, nbr_f, x_hat, d_hat, otheta, w_c, w_a, m_c,
               z_prev, f_prev, theta_prev, e_prev, du_prev, uff_prev, gain_prev, has_prev,
               probe, gains, use_gains, c):  # fmt: skip
        n, kk = nbr_w.shape
        o = np.empty((n, 40))
        flag = np.zeros(n, dtype=np.bool_)
        pi, two_pi = math.pi, 2.0 * math.pi
        mu, dt, rc, ra, dz, da = c[0], c[1], c[3], c[4], c[5], c[6]  # (c[2]: u*'s, unused)
        for i in range(n):
            px, py, pth = pose[i, 0], pose[i, 1], pose[i, 2]
            gain = nbr_w[i, 0]
            for j in range(1, kk):
                gain = gain + nbr_w[i, j]
            e0 = e1 = e2 = 0.0
            u0 = u1 = 0.0
            for j in range(kk):
                w = nbr_w[i, j]
                e0 = e0 + w * (px - nbr_pose[i, j, 0])
                e1 = e1 + w * (py - nbr_pose[i, j, 1])
                e2 = e2 + w * (pi - ((pi - (pth - nbr_pose[i, j, 2])) % two_pi))
                u0 = u0 + w * nbr_u[i, j, 0]
                u1 = u1 + w * nbr_u[i, j, 1]
            uf0, uf1 = u0 / gain, u1 / gain
            cth, sth = math.cos(pth), math.sin(pth)
            z0 = cth * e0 + sth * e1
            z1 = -sth * e0 + cth * e1
            z2 = e2
            f = (z0 * z0, z1 * z1, z2 * z2, z0 * z1, z0 * z2, z1 * z2)
            wc = w_c[i].copy()
            wa = w_a[i].copy()
            mc = m_c[i].copy()
            learn = has_prev[i] and gain == gain_prev[i]
            if learn:
                cost = 0.0
                for q in range(3):
                    cost = cost + e_prev[i, q] * c[7 + q] * e_prev[i, q]
                cu = 0.0
                for q in range(2):
                    cu = cu + du_prev[i, q] * c[10 + q] * du_prev[i, q]
                cost = cost + cu
                cjs = 0.0
                for j in range(kk):
                    a = nbr_u[i, j, 0] - uff_prev[i, 0]
                    b = nbr_u[i, j, 1] - uff_prev[i, 1]
                    cj = (0.0 + a * c[12] * a) + b * c[13] * b
                    cj = cj * (1.0 if nbr_f[i, j] else 0.0)
                    cjs = cj if j == 0 else cjs + cj
                cost = cost + cjs
                fp = f_prev[i]
                j_prev = 0.0
                j_next = 0.0
                for q in range(6):
                    j_prev = j_prev + wc[q] * fp[q] if q else wc[0] * fp[0]
                    j_next = j_next + wc[q] * f[q] if q else wc[0] * f[0]
                e_c = j_prev - (cost + mu * j_next)
                # (the actor's gradient, u* of (40), is not needed: the greedy actor below
                # replaces it)
                nf = fp[0] * fp[0] + fp[1] * fp[1] + fp[2] * fp[2] + fp[3] * fp[3] + fp[4] * fp[4]
                dc = c[16] + (nf + fp[5] * fp[5])
                nwc = np.empty(6)
                for q in range(6):
                    gcq = (e_c * fp[q]) / dc
                    nwc[q] = wc[q] - rc * (gcq + mc[q])
                    mc[q] = gcq
                # greedy actor of the new critic (step_one_floats.greedy)
                ct = gain_prev[i] * dt
                r0 = (nwc[0] * ct, 0.5 * nwc[3] * ct, 0.5 * nwc[4] * ct)
                r2 = (0.5 * nwc[4] * ct, 0.5 * nwc[5] * ct, nwc[2] * ct)
                m00 = c[18] + mu * ct * r0[0]
                m01 = c[19] + mu * ct * r0[2]
                m10 = c[20] + mu * ct * r2[0]
                m11 = c[21] + mu * ct * r2[2]
                ff = mu / (m00 * m11 - m01 * m10)
                pa, pb = ff * m11, ff * m01
                qa, qb = ff * m00, ff * m10
                for q in range(3):
                    g0 = -(pa * r0[q] - pb * r2[q])
                    g1 = -(qa * r2[q] - qb * r0[q])
                    wa[q, 0] = wa[q, 0] - ra * (wa[q, 0] - g0)
                    wa[q, 1] = wa[q, 1] - ra * (wa[q, 1] - g1)
                wc = nwc
            ul0 = z0 * wa[0, 0] + z1 * wa[1, 0] + z2 * wa[2, 0]
            ul1 = z0 * wa[0, 1] + z1 * wa[1, 1] + z2 * wa[2, 1]
            wcn = wc[0] * wc[0] + wc[1] * wc[1] + wc[2] * wc[2] + wc[3] * wc[3] + wc[4] * wc[4]
            wcn = wcn + wc[5] * wc[5]
            wan = wa[0, 0] * wa[0, 0] + wa[0, 1] * wa[0, 1] + wa[1, 0] * wa[1, 0]
            wan = wan + wa[1, 1] * wa[1, 1] + wa[2, 0] * wa[2, 0]
            wan = wan + wa[2, 1] * wa[2, 1]
            wcn, wan = math.sqrt(wcn), math.sqrt(wan)
            if not (wcn <= c[22] and wan <= c[22] and abs(ul0) <= c[23] and abs(ul1) <= c[23]):
                flag[i] = True
            du0, du1 = ul0 + probe[i, 0], ul1 + probe[i, 1]
            un0, un1 = uf0 + du0, uf1 + du1
            # observer.correct (semi-implicit) and predict, model 0
            xi0, xi1 = px - x_hat[i, 0], py - x_hat[i, 1]
            xi2 = pi - ((pi - (pth - x_hat[i, 2])) % two_pi)
            r = math.sqrt(xi0 * xi0 + xi1 * xi1 + xi2 * xi2)
            if use_gains:
                g, h = gains[i, 0], gains[i, 1]
            else:
                g = max(r, c[24]) ** (c[25] - 1.0) + c[26]
                h = max(r, c[27]) ** (c[28] - 1.0) + c[29]
            co, so = math.cos(otheta[i]), math.sin(otheta[i])
            k_d = dz * g
            dh0 = d_hat[i, 0] + k_d * (xi0 * co + xi1 * so)
            dh1 = d_hat[i, 1] + k_d * xi2
            ua0, ua1 = un0 - dh0, un1 - dh1
            k_x = da * h
            v0, v1 = ua0 + dh0, ua1 + dh1
            nx0 = x_hat[i, 0] + dt * (v0 * cth) + k_x * xi0
            nx1 = x_hat[i, 1] + dt * (v0 * sth) + k_x * xi1
            nx2 = x_hat[i, 2] + dt * v1 + k_x * xi2
            jh = wc[0] * f[0] + wc[1] * f[1] + wc[2] * f[2] + wc[3] * f[3] + wc[4] * f[4]
            jh = jh + wc[5] * f[5]
            row = (dh0, dh1, xi0, xi1, xi2, e0, e1, e2, du0, du1, uf0, uf1, pth, nx0, nx1, nx2,
                   gain, z0, z1, z2, f[0], f[1], f[2], f[3], f[4], f[5], ua0, ua1, un0, un1, jh,
                   wcn, wan)  # fmt: skip
            for q in range(33):
                o[i, q] = row[q]
            if not learn:
                flag[i] = True  # the first step (nothing learned yet): left to numpy
            for q in range(6):
                w_c[i, q] = wc[q]
                m_c[i, q] = mc[q]
            for q in range(3):
                w_a[i, q, 0] = wa[q, 0]
                w_a[i, q, 1] = wa[q, 1]
        return o, flag

    return kernel


def constants(p) -> np.ndarray:
    """The kernel's constants of ControllerParams ``p`` (the paper preset's)."""
    lp, op = p.learner, p.observer.effective()
    c = [lp.mu, p.dt_s, -0.5 * lp.mu * p.dt_s, lp.rho_critic, lp.rho_actor,
         p.dt_s * op.zeta, p.dt_s * op.alpha, *np.diag(lp.s_ii), *np.diag(lp.r_ii),
         *np.diag(lp.r_ij), *np.diag(lp.r_ii_inv), lp.critic_eps, lp.actor_eps,
         *np.asarray(lp.r_ii, dtype=float).ravel(), p.guard_weight_max, p.guard_command_max,
         op.lam, op.eta, op.chi, op.varsigma, op.gamma, op.beta]  # fmt: skip
    return np.array(c, dtype=float)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", choices=("numba", "numpy"), default="numba")
    ap.add_argument("--cache-dir", type=Path, help="NUMBA_CACHE_DIR: compile once, load after")
    ap.add_argument("--config", type=Path, help="a paper-preset scenario (default the paper's)")
    ap.add_argument("--steps", type=int, help="steps to run (default the scenario's)")
    args = ap.parse_args()
    if args.cache_dir is not None:
        os.environ["NUMBA_CACHE_DIR"] = str(args.cache_dir)
    t0 = time.perf_counter()
    import numba

    from swarm_ctl import config, sim
    from swarm_ctl.core import controller, observer, probe
    from swarm_ctl.core.learning import LearnerState
    from swarm_ctl.core.types import ControllerState, Output

    t_import = time.perf_counter() - t0
    sc = config.load(args.config or config.DEFAULT_CONFIG)
    steps = args.steps or sc.steps
    ref = sim.simulate(sc, steps=steps)
    kernel = build(cache=args.cache_dir is not None)
    p = sim.controller_params(sc, sc.wire_float32)
    cst = constants(p)
    op = p.observer.effective()
    use_gains = args.gains == "numpy"
    times = {"kernel": 0.0, "numpy": 0.0, "first": 0.0}
    calls = {"kernel": 0, "numpy": 0}
    batch, orig = controller.step_batch, controller.step

    def step(st, inp, params):
        """controller.step through the kernel (numpy where the kernel flags a row)."""
        if st.k == 0:
            t = time.perf_counter()
            r = batch(st, inp, params)
            times["numpy"] += time.perf_counter() - t
            calls["numpy"] += 1
            return r
        t = time.perf_counter()
        pr = probe.probe_signal(st.k * params.dt_s, st.probe_cs, params.probe_amplitude,
                                params.probe_decay_s)  # fmt: skip
        gains = np.zeros((inp.pose.shape[0], 2))
        if use_gains:
            xi = observer.residual(st.obs, inp.pose)
            r = np.sqrt((xi * xi).sum(axis=1))
            gains[:, 0] = observer.gain(r, op.eta, op.lam, op.chi, op.inner_gain)
            gains[:, 1] = observer.gain(r, op.gamma, op.varsigma, op.beta, op.inner_gain)
        lr = st.learner
        w_c, w_a, m_c = (np.array(x, order="C") for x in (lr.w_c, lr.w_a, lr.m_c))
        hp = np.broadcast_to(np.asarray(st.has_prev, dtype=bool), (inp.pose.shape[0],))
        first = calls["kernel"] == 0
        cc = np.ascontiguousarray  # one compiled signature: C-ordered arrays throughout
        o, flag = kernel(cc(inp.pose), cc(inp.nbr_pose), cc(inp.nbr_u), cc(inp.nbr_weight),
                         cc(inp.nbr_follower), cc(st.obs.x_hat), cc(st.obs.d_hat),
                         cc(st.obs.theta_prev), w_c, w_a, m_c, cc(st.z_prev), cc(st.f_prev),
                         cc(st.theta_prev), cc(st.e_prev), cc(st.du_prev), cc(st.uff_prev),
                         cc(st.gain_prev), cc(hp), pr, gains, use_gains, cst)  # fmt: skip
        if first:
            times["first"] = time.perf_counter() - t
        if flag.any():
            return batch(st, inp, params)
        calls["kernel"] += 1
        learner = LearnerState(w_c=w_c, w_a=w_a, m_c=m_c, m_a=lr.m_a, lm=lr.lm, lb=lr.lb,
                               ln=lr.ln, lg=lr.lg)  # fmt: skip
        obs = observer.ObserverState(x_hat=o[:, 13:16], d_hat=o[:, 0:2], theta_prev=o[:, 12],
                                     xi_prev=o[:, 2:5])  # fmt: skip
        new = ControllerState(
            k=st.k + 1, agent_id=st.agent_id, gain_prev=o[:, 16], obs=obs, learner=learner,
            w_c0=st.w_c0, w_a0=st.w_a0, probe_cs=st.probe_cs, z_prev=o[:, 17:20],
            f_prev=o[:, 20:26], theta_prev=o[:, 12], e_prev=o[:, 5:8], du_prev=o[:, 8:10],
            uff_prev=o[:, 10:12], has_prev=True, guard_count=st.guard_count,
            held_prev=np.zeros(o.shape[0], dtype=bool),
            used_prev=controller.used_mask(inp.nbr_weight),
        )  # fmt: skip
        out = Output(
            u_applied=o[:, 26:28], u_nominal=o[:, 28:30], e=o[:, 5:8], d_hat=o[:, 0:2],
            x_hat=st.obs.x_hat, j_hat=o[:, 30], wc_norm=o[:, 31], wa_norm=o[:, 32],
            guard=np.zeros(o.shape[0], dtype=bool), u_ff=o[:, 10:12],
            held=np.zeros(o.shape[0], dtype=bool), u_lateral=None,
        )  # fmt: skip
        if not first:
            times["kernel"] += time.perf_counter() - t
        return new, out

    controller.step = step
    try:
        res = sim.simulate(sc, steps=steps)
    finally:
        controller.step = orig
    print(f"numba {numba.__version__}, gains by {args.gains}; import {t_import:.2f} s; first "
          f"kernel call (compile or cache load) {times['first']:.2f} s; "
          f"cache {'on: ' + str(args.cache_dir) if args.cache_dir else 'off'}")  # fmt: skip
    nk = max(1, calls["kernel"] - 1)
    print(f"kernel steps {calls['kernel']}, numpy steps {calls['numpy']}; per kernel step "
          f"(probe, wrapping, kernel) {times['kernel'] / nk * 1e6:.1f} us; whole loop "
          f"{res.loop_s / steps * 1e6:.1f} us/step against numpy's "
          f"{ref.loop_s / steps * 1e6:.1f} (load {os.getloadavg()[0]:.2f})")  # fmt: skip
    first = None
    for name in ("pose", "u", "x_hat", "d_hat", "e", "u_nom", "j_hat", "wc_norm", "wa_norm"):
        a, b = getattr(ref, name), getattr(res, name)
        diff = np.nonzero((a != b).reshape(a.shape[0], -1).any(axis=1))[0]
        if diff.size:
            k = int(diff[0])
            print(f"{name}: differs from step {k} ({diff.size} of {a.shape[0]} steps); "
                  f"max |diff| {np.nanmax(np.abs(a - b)):.3g}")  # fmt: skip
            first = k if first is None else min(first, k)
        else:
            print(f"{name}: bit-identical")
    print("verdict: " + ("bit-identical" if first is None else f"differs from step {first}"))
    return 0 if first is None else 1


if __name__ == "__main__":
    sys.exit(main())
