"""The learner's value types: its settings (``LearnerParams``, the cost weights of (30)) and
its memory between ticks (``LearnerState``: weights, optimiser memories, the LSTD window's
sums), with the choices the settings take (docs/paper.md §4)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

OPTIMIZERS = ("sgd", "paper_momentum", "heavy_ball")
FEATURES = ("global", "body")
CRITICS = ("gradient", "lstd")
ACTORS = ("gradient", "greedy", "hewer")


# the default of LearnerParams' weight matrices: None, which __post_init__ replaces by the
# identity (typed Any so that the fields can say what they hold once built)
_IDENTITY: Any = None


@dataclass(frozen=True)
class LearnerParams:
    """Learning rates, optimiser and cost weights of (30) (paper: S = I3, R = I2, μ = 0.99)."""

    rho_critic: float = 0.1
    rho_actor: float = 0.1
    optimizer: str = "paper_momentum"
    momentum_beta: float = 0.5
    normalized: bool = True
    features: str = "body"
    mu: float = 0.99
    s_ii: np.ndarray = _IDENTITY  # (3, 3)
    r_ii: np.ndarray = _IDENTITY  # (2, 2)
    r_ij: np.ndarray = _IDENTITY  # (2, 2)
    critic: str = "gradient"  # "gradient": (36)–(38) step; "lstd": windowed least squares
    actor_eps: float = 1.0  # actor gradient normalised by actor_eps + ‖z‖² (m²)
    critic_eps: float = 1.0  # critic gradient normalised by critic_eps + ‖φ_c‖² (m⁴)
    actor: str = "gradient"  # "gradient": regression onto u* (39)–(43); "greedy": see update
    lstd_window: int = 200  # steps per LSTD policy-evaluation window
    lstd_eps: float = 1e-4  # sample weight 1/(lstd_eps + ‖φ_c‖²) (m⁴)
    lstd_reg: float = 1e-3  # ridge toward the previous critic, per sample of the window
    lstd_offpolicy: bool = False  # evaluate the actor, not actor + probe (see learning.lstd)
    # persistence of excitation: a window whose normalised Gram matrix Σ ω φφᵀ has
    # λmin/λmax below this is not solved but extended by another window (0: off)
    lstd_min_excitation: float = 0.0
    # the learner's stage cost charges the in-neighbours' inputs (30); False: only its own
    # error and input, the part of (30) its policy can change (docs/learning.md §3c)
    neighbour_cost: bool = True
    if TYPE_CHECKING:  # derived by __post_init__, not fields: R⁻¹, and its diagonal if R is
        r_ii_inv: np.ndarray = field(init=False)
        r_ii_inv_diag: np.ndarray | None = field(init=False)

    def __post_init__(self) -> None:
        for name, n in (("s_ii", 3), ("r_ii", 2), ("r_ij", 2)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.eye(n))
        object.__setattr__(self, "r_ii_inv", np.linalg.inv(self.r_ii))
        ri = self.r_ii_inv
        object.__setattr__(self, "r_ii_inv_diag", None if ri[0, 1] or ri[1, 0] else np.diag(ri))


@dataclass(frozen=True)
class LearnerState:
    """w_c (N, 6), w_a (N, 3, 2) and the optimiser memories m_c, m_a of the same shapes."""

    w_c: np.ndarray
    w_a: np.ndarray
    m_c: np.ndarray
    m_a: np.ndarray
    # LSTD accumulators of the current evaluation window (critic = "lstd"), ψ = (φ_c, 1):
    # lm (N, 7, 7) = Σ ω ψ(k)(ψ(k) − μ ψ(k+1))ᵀ, lb (N, 7) = Σ ω ψ(k) C(k), ln (N,) samples
    lm: np.ndarray
    lb: np.ndarray
    ln: np.ndarray
    # lg (N, 6, 6) = Σ ω φ_c(k) φ_c(k)ᵀ, the window's excitation (lstd_min_excitation)
    lg: np.ndarray


def init_learner(w_c: np.ndarray, w_a: np.ndarray) -> LearnerState:
    """A learner with the given initial weights and empty optimiser memory."""
    w_c = np.array(w_c, dtype=float)
    w_a = np.array(w_a, dtype=float)
    n = w_c.shape[0]
    return LearnerState(
        w_c=w_c,
        w_a=w_a,
        m_c=np.zeros_like(w_c),
        m_a=np.zeros_like(w_a),
        lm=np.zeros((n, 7, 7)),
        lb=np.zeros((n, 7)),
        ln=np.zeros(n, dtype=np.int64),
        lg=np.zeros((n, 6, 6)),
    )


def restore(s: LearnerState, mask: np.ndarray, w_c: np.ndarray, w_a: np.ndarray) -> LearnerState:
    """The learner with agents ``mask`` (N,) bool set to weights w_c (N, 6), w_a (N, 3, 2) and
    their optimiser memory and LSTD window emptied (the others unchanged)."""
    fresh = init_learner(w_c, w_a)
    m1, m2, m3 = mask[:, None], mask[:, None, None], mask
    return LearnerState(
        w_c=np.where(m1, fresh.w_c, s.w_c),
        w_a=np.where(m2, fresh.w_a, s.w_a),
        m_c=np.where(m1, 0.0, s.m_c),
        m_a=np.where(m2, 0.0, s.m_a),
        lm=np.where(m2, 0.0, s.lm),
        lb=np.where(m1, 0.0, s.lb),
        ln=np.where(m3, 0, s.ln),
        lg=np.where(m2, 0.0, s.lg),
    )
