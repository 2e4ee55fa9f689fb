"""The scenario as values: frozen dataclasses, one per table, and ``Scenario`` holding them.

Built by ``swarm_ctl.config.parse`` from a checked TOML document; every field's meaning, unit
and default is in docs/configuration.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm_common.vehicle import VehicleLimits
from swarm_common.wind import WindSpec
from swarm_ctl.core.graph import Graph
from swarm_ctl.core.learning import LearnerParams
from swarm_ctl.core.observer import ObserverParams
from swarm_ctl.core.safety import SafetyParams

SCHEMA_VERSION = 1
ZENOH_FABRICS = ("mesh", "router")
OBSERVER_COMMANDS = ("auto", "sent", "reported")


@dataclass(frozen=True)
class VehicleSpec:
    """The scenario's vehicles (all alike): actuator limits (the plant's own ``VehicleLimits``),
    the hover altitude the agents climb to (m), the autopilot personality they expect and the
    SITL frame that flies them ("unicycle": the paper's plant (5); "multicopter")."""

    limits: VehicleLimits = field(default_factory=VehicleLimits)
    altitude_m: float = 10.0
    personality: str = "ardupilot"
    frame: str = "unicycle"  # how the SITL flies them (VEHICLE_FRAMES); the paper's: unicycle
    # autopilot parameters the SITL boots every vehicle with ([vehicle.params], e.g. the
    # geofence's FENCE_ENABLE / GF_MAX_HOR_DIST; names checked by the launcher against the
    # personality's parameter set): (name, value) pairs
    params: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class LearningConfig:
    """Actor–critic options (names as in the TOML [learning] table)."""

    optimizer: str
    rho_critic: float
    rho_actor: float
    momentum_beta: float
    normalized_gradient: bool
    feedforward: str
    features: str
    probe_amplitude: tuple[float, float]
    probe_decay_s: float
    init: str
    applied: str
    learn: bool
    mu: float
    state_weight: tuple
    input_weight: tuple
    neighbour_input_weight: tuple
    actor_gain_scale: float = 1.0
    critic_scale: float = 1.0
    critic: str = "gradient"
    actor: str = "gradient"
    critic_eps: float = 1.0
    actor_eps: float = 1.0
    lstd_window_s: float = 1.0
    lstd_eps: float = 1e-4
    lstd_reg: float = 1e-3
    lstd_offpolicy: bool = False
    lstd_min_excitation: float = 0.0
    neighbour_cost: bool = True


@dataclass(frozen=True)
class TrialsConfig:
    """Seeded randomisation of the initial states for ``reproduce``."""

    count: int = 10
    seed: int = 2026
    position_spread_m: float = 0.2
    heading_spread_rad: float = 0.1


@dataclass(frozen=True)
class SwarmConfig:
    """How the launched swarm runs: transport, ports, start time and data-age limits.

    Ports on 127.0.0.1 unless a Zenoh config file says otherwise: agent i talks MAVLink on
    udpin api_port_base + i (the SITL's vehicle i sends there, PX4's convention), the SITL
    binds sitl_port_base + i, the shared GCS stream goes to gcs_port, and agent i's Zenoh peer
    listens on zenoh_base_port + i. start_s: simulated time at which every vehicle starts
    velocity control (all must hover by then; the SITL holds the clock there until each has
    answered, so the run is deterministic). setup_speed_factor: how much faster than real time
    the lock-step SITL runs the setup (arming, takeoff) before anyone is under velocity control
    (the launcher slows it in proportion beyond 8 vehicles: ``launch.setup_pace``).
    signing_secret_file: MAVLink 2 signing for every vehicle, with per-vehicle keys derived from
    the swarm secret in this file (hex, readable by its owner only; swarm_common.keys).
    zenoh_tls: mutual TLS between agents with an access-control list letting each agent publish
    only its own keys; the certificates come from zenoh_tls_dir (ca.crt, agent<i>.crt/.key,
    router.crt/.key) or, if that is empty, a throw-away CA the launcher makes in the run
    directory. With a Zenoh config file (zenoh_config) its endpoints must be tls/ and the same
    certificates and ACL are applied to it. zenoh_fabric: "mesh" (every agent a peer linked to
    every other) or "router" (every agent a client of one Zenoh router: one link each, see
    docs/launch.md); zenoh_router: the router's endpoint (tcp/HOST:PORT, tls/ with zenoh_tls)
    for a router run elsewhere; empty: the launcher starts one on zenoh_base_port.
    observer_command: the command the follower's observer predicts with: "sent" (the one
    the agent sent), "reported" (the one the autopilot reports it flew, POSITION_TARGET_LOCAL_NED,
    and every sample the agent had no time to step; docs/observer-command.md) or "auto"
    (reported in real time, sent in lock-step, where each tick flies its own command).
    link_*: a degraded network for experiments: each agent's published states are lost with
    probability link_loss, delayed by link_delay_s + U[0, link_jitter_s] (wall clock) and
    reordered with probability link_reorder, seeded by link_seed (and the agent id).
    """

    swarm_id: str = "swarm"
    zenoh_config: str = ""
    zenoh_base_port: int = 7450
    api_port_base: int = 14540
    sitl_port_base: int = 14580
    gcs_port: int = 14550
    start_s: float = 12.0
    max_neighbour_age_s: float = 0.05
    neighbour_wait_s: float = 2.0
    sample_timeout_s: float = 5.0
    setup_timeout_s: float = 60.0
    setup_speed_factor: float = 5.0
    link_loss: float = 0.0
    link_delay_s: float = 0.0
    link_jitter_s: float = 0.0
    link_reorder: float = 0.0
    link_seed: int = 0
    signing_secret_file: str = ""
    zenoh_tls: bool = False
    zenoh_tls_dir: str = ""
    zenoh_fabric: str = "router"
    zenoh_router: str = ""
    observer_command: str = "auto"

    @property
    def degraded(self) -> bool:
        """True if the experiment degrades the neighbour links (transports.degraded)."""
        return bool(self.link_loss or self.link_delay_s or self.link_jitter_s or self.link_reorder)


@dataclass(frozen=True)
class FormationConfig:
    """Formation offsets, altitude layers and the separation radius ([formation] table).

    offsets: δ_i per follower i = 1..n, metres in the paper frame (x east, y north), fixed in
    the world (they do not turn with the leader); the followers reach consensus on X_i − δ_i,
    the standard formation form of (7), so follower i settles at X_0 + δ_i. Empty: δ = 0
    (every follower onto the leader: the paper's scenario). layers, layer_step_m: vehicle i
    (0 the leader) flies at vehicle.altitude_m + (i mod layers) · layer_step_m. min_separation_m:
    the radius below which the run's minimum inter-vehicle distance is reported as a warning.
    preset: the name of the generator that made the offsets (informative only). frame:
    "world" (the offsets as above) or "leader": δ_i drawn for a leader heading east and turned
    with the heading, R(θ_i) δ_i, each agent by its own heading θ_i (consensus.rotate_offsets).
    """

    offsets: tuple[tuple[float, float], ...] = ()
    layers: int = 1
    layer_step_m: float = 0.0
    min_separation_m: float = 1.0
    preset: str = "none"
    # "world": δ fixed in the world; "leader": δ in the leader's frame, turned by each agent's
    # own heading (swarm_ctl.core.consensus.rotate_offsets)
    frame: str = "world"

    def offset_array(self, n: int) -> np.ndarray:
        """(n + 1, 2) δ with the leader's (0, 0) first."""
        out = np.zeros((n + 1, 2))
        if self.offsets:
            out[1:] = np.array(self.offsets, dtype=float)
        return out

    def heading_array(self, n: int, leader_command: tuple[float, float]) -> np.ndarray:
        """(n + 1,) φ: each slot's heading relative to the leader's while the formation turns
        with the leader's command (frame = "leader"; consensus.turn_heading_offsets), the
        leader's 0 first; all 0 in the world frame."""
        if self.frame != "leader":
            return np.zeros(n + 1)
        from swarm_ctl.core.consensus import turn_heading_offsets

        return turn_heading_offsets(self.offset_array(n), *leader_command)


@dataclass(frozen=True)
class HostShare:
    """What one host of a split swarm runs (a ``[[hosts]]`` table): its agents (0 = the
    leader), and whether the SITL and/or the Zenoh router run there."""

    name: str
    address: str
    agents: tuple[int, ...]
    sitl: bool = False
    router: bool = False


@dataclass(frozen=True)
class Scenario:
    """A whole scenario: swarm, graph, wind, controller, vehicle and run settings."""

    name: str
    description: str
    preset: str
    dt_s: float
    duration_s: float
    leader_initial: tuple[float, float, float]
    leader_command: tuple[float, float]
    follower_ids: tuple[int, ...]
    follower_initial: tuple[tuple[float, float, float], ...]
    graph: Graph
    wind: WindSpec
    observer: ObserverParams
    compensate: bool
    guard: bool
    learning: LearningConfig
    vehicle: VehicleSpec
    wire_float32: bool
    trials: TrialsConfig
    swarm: SwarmConfig = field(default_factory=SwarmConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    kanayama_gains: tuple[float, float, float] = (1.0, 1.0, 2.0)
    source: str = ""
    extra: dict = field(default_factory=dict)
    hosts: tuple[HostShare, ...] = ()  # empty: everything on one host
    # the separation safety layer ([safety], docs/safety.md); r = 0: off (the paper's default)
    safety: SafetyParams = field(default_factory=SafetyParams)

    @property
    def n(self) -> int:
        """Number of followers."""
        return len(self.follower_ids)

    @property
    def steps(self) -> int:
        """Number of control steps in the run."""
        return round(self.duration_s / self.dt_s)

    def altitude_of(self, agent_id: int) -> float:
        """Flight altitude of agent ``agent_id`` (m above home): its formation layer."""
        f = self.formation
        return self.vehicle.altitude_m + (agent_id % f.layers) * f.layer_step_m

    def altitudes(self) -> np.ndarray:
        """(n + 1,) flight altitudes, leader first (m)."""
        return np.array([self.altitude_of(i) for i in range(self.n + 1)])

    def learner_params(self) -> LearnerParams:
        """Core learner parameters from the [learning] table."""
        lc = self.learning
        return LearnerParams(
            rho_critic=lc.rho_critic,
            rho_actor=lc.rho_actor,
            optimizer=lc.optimizer,
            momentum_beta=lc.momentum_beta,
            normalized=lc.normalized_gradient,
            features=lc.features,
            mu=lc.mu,
            s_ii=np.array(lc.state_weight, dtype=float),
            r_ii=np.array(lc.input_weight, dtype=float),
            r_ij=np.array(lc.neighbour_input_weight, dtype=float),
            critic=lc.critic,
            actor=lc.actor,
            critic_eps=lc.critic_eps,
            actor_eps=lc.actor_eps,
            lstd_window=max(1, round(lc.lstd_window_s / self.dt_s)),
            lstd_eps=lc.lstd_eps,
            lstd_reg=lc.lstd_reg,
            lstd_offpolicy=lc.lstd_offpolicy,
            lstd_min_excitation=lc.lstd_min_excitation,
            neighbour_cost=lc.neighbour_cost,
        )
