"""What ``step_one`` (the float fast path) knows of a ``ControllerParams``: the settings it
covers and the constants it derives from them, computed once per params object.

The drift guard: ``KNOWN_*`` name the parameter fields the fast path was written for; a
field added elsewhere disables it (the batch code runs) until it is taught there, and
``tests/core/test_step_one.py`` fails loudly when that happens.
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np

from swarm_ctl.core import observer

KNOWN_CONTROLLER = frozenset(
    [
        "dt_s",
        "observer",
        "learner",
        "compensate",
        "applied",
        "feedforward",
        "leader_command",
        "learn",
        "probe_amplitude",
        "probe_decay_s",
        "command_float32",
        "guard",
        "guard_weight_max",
        "guard_command_max",
        "u_max",
        "kanayama_gains",
    ]
)
KNOWN_LEARNER = frozenset(
    [
        "rho_critic",
        "rho_actor",
        "optimizer",
        "momentum_beta",
        "normalized",
        "features",
        "mu",
        "s_ii",
        "r_ii",
        "r_ij",
        "critic",
        "actor_eps",
        "critic_eps",
        "actor",
        "lstd_window",
        "lstd_eps",
        "lstd_reg",
        "lstd_offpolicy",  # matters only with critic = "lstd", which runs the batch code
        "lstd_min_excitation",  # likewise
        "neighbour_cost",
    ]
)
KNOWN_OBSERVER = frozenset(
    [
        "alpha",
        "zeta",
        "gamma",
        "varsigma",
        "lam",
        "beta",
        "chi",
        "eta",
        "kind",
        "scheme",
        "inner_gain",
        "model_lag_s",
        "model_frame",
        "model_accel_m_s2",  # finite: the batch code (observer._achieved_limited)
        "model_jerk_m_s3",
    ]
)


def _diag(m: np.ndarray) -> tuple[float, ...] | None:
    m = np.asarray(m, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or np.count_nonzero(m - np.diag(np.diag(m))):
        return None
    return tuple(float(x) for x in np.diag(m))


def _checked_diag(m: np.ndarray) -> tuple[float, ...]:
    d = _diag(m)
    assert d is not None, "_Plan._check passed: every cost matrix is diagonal"
    return d


class _Plan:
    """Per-ControllerParams constants of the fast path (None ``ok``: use the batch code)."""

    def __init__(self, p) -> None:
        self.p = p  # keeps p alive: the cache is keyed by id(p)
        self.ok = self._check(p)
        if not self.ok:
            return
        lp = p.learner
        self.op = p.observer.effective()
        self.s_d = _checked_diag(lp.s_ii)
        self.r_d = _checked_diag(lp.r_ii)
        self.rij_d = _checked_diag(lp.r_ij if lp.neighbour_cost else 0.0 * lp.r_ij)
        self.rinv_d = _checked_diag(lp.r_ii_inv)
        self.r_ii = [[float(x) for x in row] for row in np.asarray(lp.r_ii, dtype=float)]
        self.kstar = -0.5 * lp.mu * p.dt_s  # (−0.5 μ) T, as optimal_command groups it
        self.dz = p.dt_s * self.op.zeta
        self.da = p.dt_s * self.op.alpha
        self.probe = p.probe_amplitude[0] != 0.0 or p.probe_amplitude[1] != 0.0
        self.clip = p.u_max[0] != math.inf or p.u_max[1] != math.inf
        self.u_hi = [float(x) for x in np.asarray(p.u_max, dtype=float)]
        self.u_lo = [float(x) for x in -np.asarray(p.u_max, dtype=float)]
        self.f32 = np.zeros(2, dtype=np.float32)
        self.lead = [float(x) for x in np.asarray(p.leader_command, dtype=float)]
        # the observer's velocity-loop model: 0 none, 1 unicycle lag, 2 multicopter
        self.model = 0 if self.op.model_lag_s == 0.0 else 2 if observer.holonomic(self.op) else 1
        self.a_m = observer.model_gain(self.op, p.dt_s)
        self.k_lead = self.op.model_lag_s / p.dt_s

    @staticmethod
    def _check(p) -> bool:
        if {f.name for f in fields(p)} != KNOWN_CONTROLLER:
            return False
        lp, op = p.learner, p.observer
        if {f.name for f in fields(lp)} != KNOWN_LEARNER:
            return False
        if {f.name for f in fields(op)} != KNOWN_OBSERVER:
            return False
        if observer.model_limited(op):
            return False
        if lp.critic != "gradient" or lp.actor not in ("gradient", "greedy"):
            return False
        if lp.features not in ("body", "global") or p.applied not in ("actor", "critic"):
            return False
        if lp.optimizer not in ("sgd", "paper_momentum", "heavy_ball"):
            return False
        if p.feedforward not in ("neighbours", "leader", "off"):
            return False
        mats = (lp.s_ii, lp.r_ii, lp.r_ij, lp.r_ii_inv)
        return all(_diag(m) is not None for m in mats)


_PLANS: dict[int, _Plan] = {}


def plan_for(p) -> _Plan:
    """The (cached) plan of ControllerParams ``p``."""
    pl = _PLANS.get(id(p))
    if pl is None or pl.p is not p:
        if len(_PLANS) > 64:
            _PLANS.clear()
        pl = _PLANS[id(p)] = _Plan(p)
    return pl


def supported(p) -> bool:
    """Whether ``controller.step`` takes the fast path for a batch of one with params ``p``."""
    return plan_for(p).ok
