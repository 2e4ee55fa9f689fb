"""Actor–critic policy iteration (35)–(43) with the corrections of docs/paper.md §4.

Critic  Ĵ_i = W_cᵀ φ_c(z),  φ_c(z) = (z1², z2², z3², z1z2, z1z3, z2z3)           (35)
Actor   û_i = W_aᵀ z,       W_a ∈ R^{3×2}                                          (39)

z is the consensus error e_i (7) in the paper's global frame ("global" features) or rotated
into the agent's body frame, z = (R(−θ_i) e_xy, e_θ) ("body" features, docs/paper.md §4.3).

Both updates for step k need e(k+1), so they run at tick k+1 (docs/paper.md §3):
    critic error  e_c = Ĵ(z(k)) − [C_i(k) + μ Ĵ(z(k+1))]                           (36)
    actor target  u*(k) = −(μT/2)(d_i + a_i0) R_ii⁻¹ Λ(θ(k))ᵀ ∂Ĵ/∂e |_{e(k+1)}       (40)
    actor error   e_a = û(k) − u*(k)                                                 (41)
Gradients: ∇_{W_c} = e_c φ_c(z(k)), ∇_{W_a} = z(k) e_aᵀ; with ``normalized`` each is divided by
critic_eps + ‖φ_c‖² resp. actor_eps + ‖z‖² (docs/paper.md §4.1 uses 1 for both; a small eps
makes the step scale-invariant). Optimisers (m is the stored memory):
    sgd:            W ← W − ρ g
    paper_momentum: W ← W − ρ g(k) − ρ g(k−1)   ((38)/(43); doubles ρ at steady state)
    heavy_ball:     m ← β m + g;  W ← W − ρ m
Alternatives (docs/learning.md says which is used and why): ``critic = "lstd"`` replaces the
critic step by windowed least-squares policy evaluation (``lstd_offpolicy``: of the actor
alone, the probe taken out through the input model); ``actor = "greedy"`` relaxes the actor
toward the critic's greedy linear policy in closed form (``greedy_actor``) instead of the
regression onto u*; ``actor = "hewer"`` holds it during an LSTD window and sets it to that
greedy policy when the window closes (Hewer/Kleinman policy iteration);
``lstd_min_excitation`` extends a window whose data do not identify all six critic weights;
``neighbour_cost = False`` leaves the neighbours' inputs out of the learner's stage cost (they
are not a function of z, so they bias the evaluation: docs/learning.md §3c).

Initial policies and the yardsticks of the reports live here too: the discounted Riccati
solution of the linearised error dynamics (``riccati``; ``coupled_riccati`` for all followers
stacked), the exact value of a linear policy
(``policy_value``), and the distance / excess cost of learned weights (``policy_report``);
those use scipy.linalg, imported only when called (the control step needs numpy alone).

The package, by job: ``types`` (``LearnerParams``, ``LearnerState``), ``basis`` (z, φ_c,
Ĵ, û and their gradients; critic weights ↔ P), ``actor_critic`` (``update``: one step of
both, the optimisers, the greedy and Hewer actors), ``lstd`` (windowed least-squares policy
evaluation) and ``lqr`` (the Riccati references, initial policies and reports). Import from
here.
"""

from swarm_ctl.core.learning.actor_critic import UpdateInfo, greedy_actor, optimal_command, update
from swarm_ctl.core.learning.basis import (
    actor,
    critic_grad_e,
    critic_grad_z,
    features,
    p_to_wc,
    phi_c,
    value,
    wc_to_p,
)
from swarm_ctl.core.learning.lqr import (
    INITS,
    PolicyReport,
    coupled_riccati,
    initial_policy,
    linear_model,
    policy_report,
    policy_value,
    riccati,
    riccati_init,
    riccati_of,
)
from swarm_ctl.core.learning.lstd import excitation
from swarm_ctl.core.learning.types import (
    ACTORS,
    CRITICS,
    FEATURES,
    OPTIMIZERS,
    LearnerParams,
    LearnerState,
    init_learner,
    restore,
)

__all__ = [
    "ACTORS",
    "CRITICS",
    "FEATURES",
    "INITS",
    "OPTIMIZERS",
    "LearnerParams",
    "LearnerState",
    "PolicyReport",
    "UpdateInfo",
    "actor",
    "coupled_riccati",
    "critic_grad_e",
    "critic_grad_z",
    "excitation",
    "features",
    "greedy_actor",
    "init_learner",
    "initial_policy",
    "linear_model",
    "optimal_command",
    "p_to_wc",
    "phi_c",
    "policy_report",
    "policy_value",
    "restore",
    "riccati",
    "riccati_init",
    "riccati_of",
    "update",
    "value",
    "wc_to_p",
]
