"""The controller's value types: what ``controller.step`` and its float fast path
``step_one`` take and give (frozen dataclasses; arrays carry a leading agent axis N).

Units and frames: poses are the paper frame (x east m, y north m, θ rad ccw from east),
commands (v m/s along the heading, w rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm_ctl.core.learning import LearnerParams, LearnerState
from swarm_ctl.core.observer import ObserverParams, ObserverState

APPLIED = ("actor", "critic", "kanayama")
FEEDFORWARDS = ("neighbours", "leader", "off")


@dataclass(frozen=True)
class ControllerParams:
    """Static settings of the followers' controllers (same for every follower of a batch)."""

    dt_s: float
    observer: ObserverParams = field(default_factory=ObserverParams)
    learner: LearnerParams = field(default_factory=LearnerParams)
    compensate: bool = True
    applied: str = "actor"
    feedforward: str = "neighbours"
    leader_command: tuple[float, float] = (0.0, 0.0)  # u0 (v m/s, w rad/s), "leader" feed-forward
    learn: bool = True
    probe_amplitude: tuple[float, float] = (0.0, 0.0)
    probe_decay_s: float = 5.0
    command_float32: bool = False
    guard: bool = True
    guard_weight_max: float = 1e6
    guard_command_max: float = 1e3
    u_max: tuple[float, float] = (math.inf, math.inf)
    kanayama_gains: tuple[float, float, float] = (1.0, 1.0, 2.0)  # k_x (1/s), k_y (1/m²), k_θ (1/m)


@dataclass(frozen=True)
class ControllerState:
    """Per-follower memory between ticks (arrays have a leading agent axis N)."""

    k: int
    agent_id: np.ndarray  # (N,) int, 1..n
    gain_prev: np.ndarray  # (N,) d_i + a_i0 at k−1 (the weights the neighbours had then)
    obs: ObserverState
    learner: LearnerState
    w_c0: np.ndarray  # initial weights, kept for resets
    w_a0: np.ndarray
    probe_cs: tuple[np.ndarray, np.ndarray]  # cos, sin of the probing phases, (N, 2, M) each
    z_prev: np.ndarray  # (N, 3) features at k−1
    f_prev: np.ndarray  # (N, 6) critic features φ_c(z(k−1))
    theta_prev: np.ndarray  # (N,) θ(k−1)
    e_prev: np.ndarray  # (N, 3) e(k−1), for the stage cost C_i(k−1)
    du_prev: np.ndarray  # (N, 2) u_nom(k−1) − u_ff(k−1)
    uff_prev: np.ndarray  # (N, 2) feed-forward used at k−1
    has_prev: bool | np.ndarray  # scalar or (N,): a transition k−1 → k exists to learn from
    guard_count: np.ndarray  # (N,) int: times the numerical guard reset this agent
    held_prev: np.ndarray | None = None  # (N,) bool: the agent held at k−1
    # (N,) int: which in-neighbours were in use at k−1 (bit j: weight of column j > 0,
    # used_mask); None: not known, only the weights' sum is compared
    used_prev: np.ndarray | None = None


@dataclass(frozen=True)
class Inputs:
    """What follower i knows at tick k.

    pose (N, 3): own measured X(k), paper frame (x east m, y north m, θ rad).
    nbr_pose (N, K, 3): in-neighbours' X_j(k) (the leader included if pinned).
    nbr_u (N, K, 2): in-neighbours' last nominal commands u_j(k−1) (leader: u_0(k−1)).
    nbr_weight (N, K): a_ij / a_i0 (0 for padding or for a neighbour treated as missing).
    nbr_follower (N, K) bool: which entries are followers (j ∈ N_i, charged in the cost).
    hold (N,) bool or None: hold this tick whatever the neighbours (an agent with every weight
    0 holds anyway).
    """

    pose: np.ndarray
    nbr_pose: np.ndarray
    nbr_u: np.ndarray
    nbr_weight: np.ndarray
    nbr_follower: np.ndarray
    hold: np.ndarray | None = None


@dataclass(frozen=True)
class Output:
    """u_applied (N, 2): command sent to the vehicle (v m/s, w rad/s); u_nominal (N, 2): the
    consensus command before compensation; plus the per-step log record."""

    u_applied: np.ndarray
    u_nominal: np.ndarray
    e: np.ndarray
    d_hat: np.ndarray
    x_hat: np.ndarray
    j_hat: np.ndarray
    wc_norm: np.ndarray
    wa_norm: np.ndarray
    guard: np.ndarray  # (N,) bool: the numerical guard fired this tick
    u_ff: np.ndarray | None = None  # (N, 2) feed-forward in u_nominal
    held: np.ndarray | None = None  # (N,) bool: the agent held this tick
    # (N,) the multicopter model's lateral command (m/s, body left; controller.lateral_command)
    u_lateral: np.ndarray | None = None
