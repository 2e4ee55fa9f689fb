"""Scenario configuration: TOML -> frozen dataclasses, with errors a person can act on.

Every table is checked against a schema: an unknown key, a missing key, a wrong type or an
out-of-range value raises ``ConfigError`` naming the file, the key, the value and what is
allowed. ``[controller] preset`` ("policy_iteration", "corrected" or "literal") supplies the defaults of
every option that docs/paper.md §2/§4 discusses; any option written explicitly overrides the preset
(docs/learning.md says what each preset learns).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarm_common.vehicle import PERSONALITIES, VEHICLE_FRAMES, VehicleLimits
from swarm_common.wind import WIND_KINDS, WindSpec
from swarm_ctl.core.controller import APPLIED, FEEDFORWARDS, ControllerParams
from swarm_ctl.core.graph import Graph, GraphError
from swarm_ctl.core.learning import (
    ACTORS,
    CRITICS,
    FEATURES,
    INITS,
    OPTIMIZERS,
    LearnerParams,
    initial_policy,
)
from swarm_ctl.core.observer import INNER_GAINS, KINDS, SCHEMES, ObserverParams

SCHEMA_VERSION = 1
PRESETS = ("policy_iteration", "corrected", "literal")
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "paper.toml"

# Option defaults per preset (docs/paper.md §2 observer scheme, §4 actor–critic corrections).
PRESET_DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "corrected": {
        "controller": {"guard": True},
        "observer": {"scheme": "semi_implicit"},
        "learning": {
            "normalized_gradient": True,
            "feedforward": "neighbours",
            "features": "body",
            "probe_amplitude": [0.05, 0.05],
            "probe_decay_s": 5.0,
            "init": "riccati",
        },
    },
    # the corrected algorithm with a critic that evaluates (scale-invariant TD step) and an
    # actor that is the critic's greedy policy, from an admissible non-optimal start: filled in
    # below from "corrected"
    "policy_iteration": {},
    "literal": {
        "controller": {"guard": False},
        "observer": {"scheme": "explicit"},
        "learning": {
            "normalized_gradient": False,
            "feedforward": "off",
            "features": "global",
            "probe_amplitude": [0.0, 0.0],
            "probe_decay_s": 5.0,
            "init": "zero",
        },
    },
}

PRESET_DEFAULTS["policy_iteration"] = {
    **PRESET_DEFAULTS["corrected"],
    "learning": {
        **PRESET_DEFAULTS["corrected"]["learning"],
        "init": "own_value",
        "actor_gain_scale": 0.3,
        "actor": "greedy",
        "critic_eps": 1e-4,
    },
}


class ConfigError(ValueError):
    """A configuration mistake; the message is one line meant for the user."""


@dataclass(frozen=True)
class VehicleSpec:
    """The scenario's vehicles (all alike): actuator limits (the plant's own ``VehicleLimits``),
    the hover altitude the agents climb to (m), the autopilot personality they expect and the
    SITL frame that flies them ("unicycle": the paper's plant (5); "multicopter")."""

    limits: VehicleLimits = field(default_factory=VehicleLimits)
    altitude_m: float = 10.0
    personality: str = "ardupilot"
    frame: str = "unicycle"  # how the SITL flies them (VEHICLE_FRAMES); the paper's: unicycle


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


ZENOH_FABRICS = ("mesh", "router")
OBSERVER_COMMANDS = ("auto", "sent", "reported")


def check_zenoh_keys(swarm: SwarmConfig, src: str) -> None:
    """The [swarm] Zenoh keys together: one way to say where the agents connect, and TLS
    settings that cannot apply are an error, never ignored."""
    if swarm.zenoh_tls_dir and not swarm.zenoh_tls:
        raise ConfigError(
            f"{src}: swarm.zenoh_tls_dir = {swarm.zenoh_tls_dir!r} with swarm.zenoh_tls = "
            "false: the certificates would not be used; set swarm.zenoh_tls = true"
        )
    if swarm.zenoh_router:
        from transports.zenoh_transport import check_endpoint

        try:
            check_endpoint(swarm.zenoh_router, "swarm.zenoh_router")
        except ValueError as exc:
            raise ConfigError(f"{src}: {exc}") from None
        if swarm.zenoh_fabric != "router":
            raise ConfigError(
                f"{src}: swarm.zenoh_router = {swarm.zenoh_router!r} with swarm.zenoh_fabric = "
                f"{swarm.zenoh_fabric!r}: a router endpoint needs swarm.zenoh_fabric = 'router'"
            )
        if swarm.zenoh_config:
            raise ConfigError(
                f"{src}: swarm.zenoh_router and swarm.zenoh_config = {swarm.zenoh_config!r}: "
                "give one (the config file's connect endpoints name the router)"
            )
        proto = swarm.zenoh_router.split("/", 1)[0]
        if (proto == "tls") != swarm.zenoh_tls:
            want = "tls/" if swarm.zenoh_tls else "tcp/"
            raise ConfigError(
                f"{src}: swarm.zenoh_router = {swarm.zenoh_router!r}: must be {want}HOST:PORT "
                f"with swarm.zenoh_tls = {str(swarm.zenoh_tls).lower()}"
            )
    if swarm.zenoh_config and swarm.zenoh_fabric == "router":
        raise ConfigError(
            f"{src}: swarm.zenoh_fabric = 'router' with swarm.zenoh_config = "
            f"{swarm.zenoh_config!r}: the config file decides the fabric; leave "
            "swarm.zenoh_fabric at 'mesh' or give swarm.zenoh_router instead of the file"
        )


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
    preset: the name of the generator that made the offsets (informative only).
    """

    offsets: tuple[tuple[float, float], ...] = ()
    layers: int = 1
    layer_step_m: float = 0.0
    min_separation_m: float = 1.0
    preset: str = "none"

    def offset_array(self, n: int) -> np.ndarray:
        """(n + 1, 2) δ with the leader's (0, 0) first."""
        out = np.zeros((n + 1, 2))
        if self.offsets:
            out[1:] = np.array(self.offsets, dtype=float)
        return out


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


# --------------------------------------------------------------------------- schema helpers

_REQUIRED = object()


class _Table:
    """Reads one TOML table, tracking which keys were used, raising ConfigError on misuse."""

    def __init__(self, src: str, name: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{src}: [{name}] must be a table, got {type(data).__name__}")
        self.src, self.name, self.data, self.used = src, name, data, set()

    def _where(self, key: str) -> str:
        return f"{self.src}: {self.name + '.' if self.name else ''}{key}"

    def get(
        self,
        key: str,
        kind: type | tuple,
        default: Any = _REQUIRED,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        choices: tuple | None = None,
        length: int | None = None,
    ) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                raise ConfigError(f"{self._where(key)} is missing (required)")
            return default
        v = self.data[key]
        where = self._where(key)
        if length is not None:
            if not isinstance(v, list) or len(v) != length:
                raise ConfigError(f"{where} = {v!r}: must be a list of {length} numbers")
            return tuple(self._scalar(where, x, kind, lo, hi, lo_open, None) for x in v)
        return self._scalar(where, v, kind, lo, hi, lo_open, choices)

    @staticmethod
    def _scalar(where, v, kind, lo, hi, lo_open, choices):
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if (kind is int and isinstance(v, bool)) or not isinstance(v, kind):
            names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            raise ConfigError(f"{where} = {v!r}: must be of type {names}")
        if isinstance(v, float) and math.isnan(v):
            raise ConfigError(f"{where} = nan: must be a number")
        if choices is not None and v not in choices:
            raise ConfigError(f"{where} = {v!r}: must be one of {', '.join(map(str, choices))}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise ConfigError(f"{where} = {v!r}: must be {'>' if lo_open else '>='} {lo}")
        if hi is not None and v > hi:
            raise ConfigError(f"{where} = {v!r}: must be <= {hi}")
        return v

    def matrix(self, key: str, n: int, default: Any) -> tuple:
        self.used.add(key)
        v = self.data.get(key, default)
        where = self._where(key)
        ok = isinstance(v, list) and len(v) == n
        ok = ok and all(isinstance(r, list) and len(r) == n for r in v)
        ok = ok and all(
            isinstance(x, int | float) and not isinstance(x, bool) for r in v for x in r
        )
        if not ok:
            raise ConfigError(f"{where} = {v!r}: must be a {n}x{n} matrix of numbers")
        m = np.array(v, dtype=float)
        if not np.allclose(m, m.T) or np.any(np.linalg.eigvalsh(m) < -1e-12):
            raise ConfigError(f"{where} = {v!r}: must be symmetric positive semi-definite")
        return tuple(tuple(float(x) for x in r) for r in v)

    def table(self, key: str, required: bool = True) -> _Table:
        self.used.add(key)
        if key not in self.data:
            if required:
                raise ConfigError(f"{self._where(key)} is missing (required table)")
            return _Table(self.src, key, {})
        return _Table(self.src, f"{self.name + '.' if self.name else ''}{key}", self.data[key])

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            allowed = ", ".join(sorted(self.used))
            raise ConfigError(f"{self._where(unknown[0])}: unknown key (allowed here: {allowed})")


def _pose(t: _Table, key: str) -> tuple[float, float, float]:
    return t.get(key, float, length=3)


def _wind(t: _Table) -> WindSpec:
    w = WindSpec(
        kind=t.get("kind", str, "paper", choices=WIND_KINDS),
        mean=t.get("mean", float, (0.0, 0.0), length=2),
        amplitude=t.get("amplitude", float, (0.0, 0.0), length=2),
        frequency_hz=t.get("frequency_hz", float, (0.0, 0.0), length=2, lo=0.0),
        phase_rad=t.get("phase_rad", float, (0.0, 0.0), length=2),
        sigma=t.get("sigma", float, (0.0, 0.0), length=2, lo=0.0),
        length_m=t.get("length_m", float, 50.0, lo=0.0, lo_open=True),
        airspeed_m_s=t.get("airspeed_m_s", float, 5.0, lo=0.0, lo_open=True),
        seed=t.get("seed", int, 0, lo=0),
    )
    t.done()
    return w


def parse(data: dict, src: str = "<config>") -> Scenario:
    """Validate a parsed TOML document and build the Scenario."""
    top = _Table(src, "", data)
    ver = top.get("schema_version", int)
    if ver != SCHEMA_VERSION:
        raise ConfigError(f"{src}: schema_version = {ver!r}: must be {SCHEMA_VERSION}")
    name = top.get("name", str)
    description = top.get("description", str, "")

    ctl = top.table("controller", required=False)
    preset = ctl.get("preset", str, "corrected", choices=PRESETS)
    applied = ctl.get("applied", str, "actor", choices=APPLIED)
    kanayama_gains = ctl.get("kanayama_gains", float, (1.0, 1.0, 2.0), length=2 + 1, lo=0.0)
    compensate = ctl.get("compensate", bool, True)
    pdef = PRESET_DEFAULTS[preset]
    guard = ctl.get("guard", bool, pdef["controller"]["guard"])
    ctl.done()

    tim = top.table("timing")
    dt_s = tim.get("dt_s", float, lo=0.0, lo_open=True, hi=1.0)
    duration_s = tim.get("duration_s", float, lo=0.0, lo_open=True, hi=86400.0)
    tim.done()

    ld = top.table("leader")
    leader_initial = _pose(ld, "initial")
    leader_command = ld.get("command", float, length=2)
    ld.done()

    fl = top.get("followers", list)
    if not fl:
        raise ConfigError(f"{src}: followers = []: must list at least one [[followers]] table")
    ids, inits = [], []
    for idx, f in enumerate(fl):
        ft = _Table(src, f"followers[{idx}]", f)
        fid = ft.get("id", int, lo=1)
        ids.append(fid)
        inits.append(_pose(ft, "initial"))
        ft.done()
    if ids != list(range(1, len(ids) + 1)):
        raise ConfigError(f"{src}: followers ids = {ids}: must be 1..{len(ids)} in order")

    gt = top.table("graph")
    edges = gt.get("edges", list)
    pins = gt.get("pins", list)
    gt.done()
    try:
        for e in edges:
            if not (isinstance(e, list) and len(e) == 3):
                raise GraphError(f"edge {e!r}: must be [i, j, a_ij] (i receives from j)")
        for pn in pins:
            if not (isinstance(pn, list) and len(pn) == 2):
                raise GraphError(f"pin {pn!r}: must be [i, a_i0]")
        graph = Graph.from_edges(
            len(ids),
            [(int(i), int(j), float(w)) for i, j, w in edges],
            [(int(i), float(w)) for i, w in pins],
        )
    except (GraphError, TypeError, ValueError) as exc:
        raise ConfigError(f"{src}: graph: {exc}") from None

    wind = _wind(top.table("wind", required=False))

    ot = top.table("observer", required=False)
    od = ObserverParams()
    obs = ObserverParams(
        alpha=ot.get("alpha", float, od.alpha, lo=0.0, lo_open=True),
        zeta=ot.get("zeta", float, od.zeta, lo=0.0, lo_open=True),
        gamma=ot.get("gamma", float, od.gamma, lo=0.0, lo_open=True, hi=1.0),
        varsigma=ot.get("varsigma", float, od.varsigma, lo=0.0, lo_open=True),
        lam=ot.get("lambda", float, od.lam, lo=0.0, lo_open=True),
        beta=ot.get("beta", float, od.beta, lo=0.0),
        chi=ot.get("chi", float, od.chi, lo=0.0),
        eta=ot.get("eta", float, od.eta, lo=0.0, lo_open=True, hi=1.0),
        kind=ot.get("kind", str, "ineso", choices=KINDS),
        scheme=ot.get("scheme", str, pdef["observer"]["scheme"], choices=SCHEMES),
        inner_gain=ot.get("inner_gain", str, "gamma_minus_1", choices=INNER_GAINS),
        # the velocity-loop lag the observer's prediction assumes (s; 0: the paper's model),
        # in the vehicle's frame (set below): docs/multicopter.md
        model_lag_s=ot.get("model_lag_s", float, 0.0, lo=0.0, hi=60.0),
    )
    ot.done()

    lt = top.table("learning", required=False)
    ldef = pdef["learning"]
    learning = LearningConfig(
        optimizer=lt.get("optimizer", str, "paper_momentum", choices=OPTIMIZERS),
        rho_critic=lt.get("rho_critic", float, 0.1, lo=0.0),
        rho_actor=lt.get("rho_actor", float, 0.1, lo=0.0),
        momentum_beta=lt.get("momentum_beta", float, 0.5, lo=0.0, hi=0.999),
        normalized_gradient=lt.get("normalized_gradient", bool, ldef["normalized_gradient"]),
        feedforward=lt.get("feedforward", str, ldef["feedforward"], choices=FEEDFORWARDS),
        features=lt.get("features", str, ldef["features"], choices=FEATURES),
        probe_amplitude=lt.get(
            "probe_amplitude", float, tuple(ldef["probe_amplitude"]), length=2, lo=0.0
        ),
        probe_decay_s=lt.get("probe_decay_s", float, ldef["probe_decay_s"], lo=0.0, lo_open=True),
        init=lt.get("init", str, ldef["init"], choices=INITS),
        applied=applied,
        learn=lt.get("enabled", bool, True),
        mu=lt.get("mu", float, 0.99, lo=0.0, lo_open=True, hi=1.0),
        state_weight=lt.matrix("state_weight", 3, np.eye(3).tolist()),
        input_weight=lt.matrix("input_weight", 2, np.eye(2).tolist()),
        neighbour_input_weight=lt.matrix("neighbour_input_weight", 2, np.eye(2).tolist()),
        actor_gain_scale=lt.get("actor_gain_scale", float, ldef.get("actor_gain_scale", 1.0),
                                lo=0.0, hi=1e3),
        critic_scale=lt.get("critic_scale", float, ldef.get("critic_scale", 1.0), lo=0.0,
                            hi=1e3),
        critic=lt.get("critic", str, ldef.get("critic", "gradient"), choices=CRITICS),
        actor=lt.get("actor", str, ldef.get("actor", "gradient"), choices=ACTORS),
        actor_eps=lt.get("actor_eps", float, ldef.get("actor_eps", 1.0), lo=0.0, lo_open=True),
        critic_eps=lt.get("critic_eps", float, ldef.get("critic_eps", 1.0), lo=0.0,
                          lo_open=True),
        lstd_window_s=lt.get("lstd_window_s", float, ldef.get("lstd_window_s", 1.0), lo=0.0,
                             lo_open=True, hi=3600.0),
        lstd_eps=lt.get("lstd_eps", float, ldef.get("lstd_eps", 1e-4), lo=0.0, lo_open=True),
        lstd_reg=lt.get("lstd_reg", float, ldef.get("lstd_reg", 1e-3), lo=0.0),
        lstd_offpolicy=lt.get("lstd_offpolicy", bool, ldef.get("lstd_offpolicy", False)),
        lstd_min_excitation=lt.get("lstd_min_excitation", float,
                                   ldef.get("lstd_min_excitation", 0.0), lo=0.0, hi=1.0),
        neighbour_cost=lt.get("neighbour_cost", bool, ldef.get("neighbour_cost", True)),
    )  # fmt: skip
    if learning.actor == "greedy" and learning.features != "body":
        raise ConfigError(
            f'{src}: learning.actor = "greedy": needs features = "body" (got {learning.features!r})'
        )
    if learning.actor == "hewer" and learning.critic != "lstd":
        raise ConfigError(
            f'{src}: learning.actor = "hewer": needs critic = "lstd" (the actor steps when an '
            f"evaluation window closes; got critic = {learning.critic!r})"
        )
    if learning.actor == "hewer" and learning.features != "body":
        raise ConfigError(
            f'{src}: learning.actor = "hewer": needs features = "body" (got {learning.features!r})'
        )
    if learning.init == "own_value":
        lp = LearnerParams(mu=learning.mu, s_ii=np.array(learning.state_weight),
                           r_ii=np.array(learning.input_weight), features="body")  # fmt: skip
        try:
            initial_policy("own_value", graph.gain, *leader_command, np.zeros(len(ids)), lp,
                           dt_s, learning.actor_gain_scale)  # fmt: skip
        except ValueError:
            raise ConfigError(
                f"{src}: learning.actor_gain_scale = {learning.actor_gain_scale!r}: this actor "
                'has no finite value (not admissible); init = "own_value" needs a smaller scale'
            ) from None
    if learning.init == "zero":
        for key in ("actor_gain_scale", "critic_scale"):
            if key in lt.data and lt.data[key] != 1.0:
                raise ConfigError(
                    f"{src}: learning.{key} = {lt.data[key]!r}: has no effect with "
                    'init = "zero" (use init = "riccati" or "own_value")'
                )
    lt.done()
    if np.any(np.linalg.eigvalsh(np.array(learning.input_weight)) <= 0):
        raise ConfigError(f"{src}: learning.input_weight: must be positive definite (R_ii⁻¹)")

    vt = top.table("vehicle", required=False)
    veh = VehicleSpec(
        limits=VehicleLimits(
            max_speed_m_s=vt.get("max_speed_m_s", float, math.inf, lo=0.0, lo_open=True),
            max_yaw_rate_rad_s=vt.get("max_yaw_rate_rad_s", float, math.inf, lo=0.0, lo_open=True),
            velocity_lag_s=vt.get("velocity_lag_s", float, 0.0, lo=0.0),
            max_accel_m_s2=vt.get("max_accel_m_s2", float, math.inf, lo=0.0, lo_open=True),
            max_jerk_m_s3=vt.get("max_jerk_m_s3", float, math.inf, lo=0.0, lo_open=True),
            drag_time_s=vt.get("drag_time_s", float, 3.0, lo=0.0, lo_open=True, hi=1e6),
        ),
        altitude_m=vt.get("altitude_m", float, 10.0, lo=0.0, lo_open=True),
        personality=vt.get("personality", str, "ardupilot", choices=PERSONALITIES),
        frame=vt.get("frame", str, "unicycle", choices=VEHICLE_FRAMES),
    )
    vt.done()
    if obs.model_lag_s > 0.0:
        obs = replace(obs, model_frame=veh.frame)
    if veh.frame == "unicycle":
        for key in ("max_accel_m_s2", "max_jerk_m_s3", "drag_time_s"):
            if key in vt.data:
                raise ConfigError(
                    f'{src}: vehicle.{key}: applies to frame = "multicopter" only (the '
                    "unicycle is the paper's plant: speed, yaw-rate limits and lag)"
                )

    wt = top.table("wire", required=False)
    wire = wt.get("float32", bool, False)
    wt.done()

    tt = top.table("trials", required=False)
    trials = TrialsConfig(
        count=tt.get("count", int, 10, lo=1, hi=10000),
        seed=tt.get("seed", int, 2026, lo=0),
        position_spread_m=tt.get("position_spread_m", float, 0.2, lo=0.0),
        heading_spread_rad=tt.get("heading_spread_rad", float, 0.1, lo=0.0),
    )
    tt.done()
    st = top.table("swarm", required=False)
    sd = SwarmConfig()
    port = {"lo": 1, "hi": 65535}
    swarm = SwarmConfig(
        swarm_id=st.get("swarm_id", str, name),
        zenoh_config=st.get("zenoh_config", str, ""),
        zenoh_base_port=st.get("zenoh_base_port", int, sd.zenoh_base_port, **port),
        api_port_base=st.get("api_port_base", int, sd.api_port_base, **port),
        sitl_port_base=st.get("sitl_port_base", int, sd.sitl_port_base, **port),
        gcs_port=st.get("gcs_port", int, sd.gcs_port, **port),
        start_s=st.get("start_s", float, sd.start_s, lo=0.0, lo_open=True, hi=3600.0),
        max_neighbour_age_s=st.get("max_neighbour_age_s", float, sd.max_neighbour_age_s,
                                   lo=0.0, lo_open=True),
        neighbour_wait_s=st.get("neighbour_wait_s", float, sd.neighbour_wait_s, lo=0.0,
                                lo_open=True),
        sample_timeout_s=st.get("sample_timeout_s", float, sd.sample_timeout_s, lo=0.0,
                                lo_open=True),
        setup_timeout_s=st.get("setup_timeout_s", float, sd.setup_timeout_s, lo=0.0,
                               lo_open=True),
        setup_speed_factor=st.get("setup_speed_factor", float, sd.setup_speed_factor, lo=0.0,
                                  lo_open=True, hi=100.0),
        link_loss=st.get("link_loss", float, 0.0, lo=0.0, hi=1.0),
        link_delay_s=st.get("link_delay_s", float, 0.0, lo=0.0, hi=10.0),
        link_jitter_s=st.get("link_jitter_s", float, 0.0, lo=0.0, hi=10.0),
        link_reorder=st.get("link_reorder", float, 0.0, lo=0.0, hi=1.0),
        link_seed=st.get("link_seed", int, 0, lo=0),
        signing_secret_file=st.get("signing_secret_file", str, ""),
        zenoh_tls=st.get("zenoh_tls", bool, False),
        zenoh_tls_dir=st.get("zenoh_tls_dir", str, ""),
        zenoh_fabric=st.get("zenoh_fabric", str, sd.zenoh_fabric, choices=ZENOH_FABRICS),
        zenoh_router=st.get("zenoh_router", str, ""),
        observer_command=st.get("observer_command", str, sd.observer_command,
                                choices=OBSERVER_COMMANDS),
    )  # fmt: skip
    st.done()
    check_zenoh_keys(swarm, src)
    if not re.fullmatch(r"[A-Za-z0-9_\-]+", swarm.swarm_id):
        raise ConfigError(
            f"{src}: swarm.swarm_id = {swarm.swarm_id!r}: must be letters, digits, _ or -"
        )
    fo = top.table("formation", required=False)
    offsets = fo.get("offsets", list, [])
    if offsets and (
        len(offsets) != len(ids)
        or not all(isinstance(o, list) and len(o) == 2 for o in offsets)
        or not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                   for o in offsets for x in o)
    ):  # fmt: skip
        raise ConfigError(
            f"{src}: formation.offsets: must be {len(ids)} pairs [dx_m, dy_m] (one per follower)"
        )
    formation = FormationConfig(
        offsets=tuple((float(a), float(b)) for a, b in offsets),
        layers=fo.get("layers", int, 1, lo=1, hi=100),
        layer_step_m=fo.get("layer_step_m", float, 0.0, lo=0.0, hi=100.0),
        min_separation_m=fo.get("min_separation_m", float, 1.0, lo=0.0),
        preset=fo.get("preset", str, "custom" if offsets else "none"),
    )
    fo.done()
    extra = {}
    for key in ("sitl", "hosts"):
        if key in data:
            top.used.add(key)
            extra[key] = data[key]
    top.done()
    if "hosts" in extra:  # a swarm split over hosts (swarm_ctl/hosts.py)
        from swarm_ctl.hosts import parse_hosts

        parse_hosts(extra["hosts"], len(ids) + 1, swarm, src)

    return Scenario(
        name=name,
        description=description,
        preset=preset,
        dt_s=dt_s,
        duration_s=duration_s,
        leader_initial=leader_initial,
        leader_command=leader_command,
        follower_ids=tuple(ids),
        follower_initial=tuple(inits),
        graph=graph,
        wind=wind,
        observer=obs,
        compensate=compensate,
        guard=guard,
        learning=learning,
        vehicle=veh,
        wire_float32=wire,
        trials=trials,
        swarm=swarm,
        formation=formation,
        kanayama_gains=kanayama_gains,
        source=src,
        extra=extra,
    )


def resolve(path: str | Path | None) -> Path:
    """A config path as given, or a bare name looked up in configs/ (``paper`` -> paper.toml)."""
    if path is None:
        return DEFAULT_CONFIG
    p = Path(path)
    if p.exists():
        return p
    for cand in (CONFIG_DIR / p, CONFIG_DIR / f"{p}.toml"):
        if cand.exists():
            return cand
    raise ConfigError(f"{path}: no such config file (looked in . and {CONFIG_DIR})")


def read_toml(p: Path) -> dict:
    """The TOML document at ``p``; a file that cannot be read or parsed is a one-line
    ``ConfigError`` naming it."""
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror}") from None


def load(path: str | Path | None = None, overrides: dict | None = None) -> Scenario:
    """Load and validate a scenario TOML file (default configs/paper.toml).

    ``overrides`` is a nested dict merged over the file's tables before validation, so that
    ``reproduce`` can vary one option while keeping the checks.
    """
    p = resolve(path)
    data = read_toml(p)
    if overrides:
        data = merge(data, overrides)
    return parse(data, str(p))


def merge(base: dict, over: dict) -> dict:
    """Recursive dict merge (over wins); lists and scalars are replaced."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def dump_toml(data: dict) -> str:
    """Serialise a parsed scenario (nested dicts, lists, scalars) back to TOML.

    Enough for what ``tomllib`` gives for our files: tables, arrays of tables, arrays of
    numbers/strings/arrays, strings, booleans, integers and floats (inf and nan included).
    """

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if math.isnan(v):
                return "nan"
            if math.isinf(v):
                return "inf" if v > 0 else "-inf"
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    def is_table_array(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    lines: list[str] = []

    def emit(table: dict, path: str) -> None:
        plain = {
            k: v for k, v in table.items() if not isinstance(v, dict) and not is_table_array(v)
        }
        for k, v in plain.items():
            lines.append(f"{k} = {scalar(v)}")
        for k, v in table.items():
            name = f"{path}.{k}" if path else k
            if isinstance(v, dict):
                lines.append(f"\n[{name}]")
                emit(v, name)
            elif is_table_array(v):
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    emit(item, name)

    emit(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def check_ports(sc: Scenario) -> None:
    """The [swarm] port ranges of a launched swarm must fit in 1..65535 and not overlap
    (checked when a swarm is launched, not for the in-process simulation)."""
    src, swarm = sc.source, sc.swarm
    n_agents = sc.n + 1
    ranges = {
        "swarm.api_port_base": (swarm.api_port_base, n_agents),
        "swarm.sitl_port_base": (swarm.sitl_port_base, n_agents),
        # the mesh: agent i listens on base + i; a star: the launched router on base only
        "swarm.zenoh_base_port": (
            swarm.zenoh_base_port,
            1 if swarm.zenoh_fabric == "router" else n_agents,
        ),
        "swarm.gcs_port": (swarm.gcs_port, 1),
    }
    names = list(ranges)
    for a_i, a in enumerate(names):
        if ranges[a][0] + ranges[a][1] - 1 > 65535:
            raise ConfigError(
                f"{src}: {a} = {ranges[a][0]}: ports up to {a} + {n_agents - 1} must be <= 65535"
            )
        for b in names[a_i + 1 :]:
            (p0, c0), (p1, c1) = ranges[a], ranges[b]
            if p0 < p1 + c1 and p1 < p0 + c0:
                raise ConfigError(
                    f"{src}: {a} = {p0} and {b} = {p1}: port ranges overlap "
                    f"({n_agents} agents need {a} .. {p0 + c0 - 1}, {b} .. {p1 + c1 - 1})"
                )


# ------------------------------------------------------- from a scenario to the controller


def controller_params(sc: Scenario, wire_float32: bool | None = None) -> ControllerParams:
    """The followers' ControllerParams for a scenario (shared with the agent process)."""
    lc = sc.learning
    return ControllerParams(
        dt_s=sc.dt_s,
        observer=sc.observer,
        learner=sc.learner_params(),
        compensate=sc.compensate,
        applied=lc.applied,
        feedforward=lc.feedforward,
        leader_command=tuple(sc.leader_command),
        learn=lc.learn,
        probe_amplitude=lc.probe_amplitude,
        probe_decay_s=lc.probe_decay_s,
        command_float32=sc.wire_float32 if wire_float32 is None else wire_float32,
        guard=sc.guard,
        u_max=(sc.vehicle.limits.max_speed_m_s, sc.vehicle.limits.max_yaw_rate_rad_s),
        kanayama_gains=sc.kanayama_gains,
    )


def initial_weights(
    sc: Scenario, ids: np.ndarray, theta0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Initial (w_c (N, 6), w_a (N, 3, 2)) for followers ``ids`` with initial headings theta0,
    from ``[learning] init``, ``actor_gain_scale`` and ``critic_scale`` (learning.initial_policy).
    """
    lc = sc.learning
    gain = sc.graph.gain[ids - 1]
    v0, w0 = sc.leader_command
    try:
        return initial_policy(
            lc.init, gain, v0, w0, theta0, sc.learner_params(), sc.dt_s,
            lc.actor_gain_scale, lc.critic_scale,
        )  # fmt: skip
    except ValueError as exc:
        raise ConfigError(
            f"{sc.source}: learning.actor_gain_scale = {lc.actor_gain_scale!r} with "
            f'init = "{lc.init}": {exc}'
        ) from None
