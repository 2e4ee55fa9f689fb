"""The scenario's tables one by one: the keys of each (``Field`` specs), read from a ``Table``
into its dataclass, with the checks that span keys of one table."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from swarm_common.schema import ConfigError, Field, Table
from swarm_common.vehicle import PERSONALITIES, VEHICLE_FRAMES, VehicleLimits
from swarm_common.wind import WIND_KINDS, WindSpec
from swarm_ctl.config.model import FormationConfig, LearningConfig, TrialsConfig, VehicleSpec
from swarm_ctl.config.presets import PRESET_DEFAULTS, PRESETS
from swarm_ctl.core.consensus import FORMATION_FRAMES
from swarm_ctl.core.controller import APPLIED, FEEDFORWARDS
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
from swarm_ctl.core.safety import SafetyParams

WIND = [
    Field("kind", str, "paper", choices=WIND_KINDS),
    Field("mean", float, (0.0, 0.0), length=2),
    Field("amplitude", float, (0.0, 0.0), length=2),
    Field("frequency_hz", float, (0.0, 0.0), length=2, lo=0.0),
    Field("phase_rad", float, (0.0, 0.0), length=2),
    Field("sigma", float, (0.0, 0.0), length=2, lo=0.0),
    Field("length_m", float, 50.0, lo=0.0, lo_open=True),
    Field("airspeed_m_s", float, 5.0, lo=0.0, lo_open=True),
    Field("seed", int, 0, lo=0),
]

TRIALS = [
    Field("count", int, 10, lo=1, hi=10000),
    Field("seed", int, 2026, lo=0),
    Field("position_spread_m", float, 0.2, lo=0.0),
    Field("heading_spread_rad", float, 0.1, lo=0.0),
]

VEHICLE_LIMITS = [
    Field("max_speed_m_s", float, math.inf, lo=0.0, lo_open=True),
    Field("max_yaw_rate_rad_s", float, math.inf, lo=0.0, lo_open=True),
    Field("velocity_lag_s", float, 0.0, lo=0.0),
    Field("max_accel_m_s2", float, math.inf, lo=0.0, lo_open=True),
    Field("max_jerk_m_s3", float, math.inf, lo=0.0, lo_open=True),
    Field("drag_time_s", float, 3.0, lo=0.0, lo_open=True, hi=1e6),
]
MULTICOPTER_ONLY = ("max_accel_m_s2", "max_jerk_m_s3", "drag_time_s")


def read_controller(top: Table) -> dict[str, Any]:
    """[controller]: preset, applied, kanayama_gains, compensate and guard."""
    ctl = top.table("controller", required=False)
    out = ctl.read(
        [
            Field("preset", str, "corrected", choices=PRESETS),
            Field("applied", str, "actor", choices=APPLIED),
            Field("kanayama_gains", float, (1.0, 1.0, 2.0), length=3, lo=0.0),
            Field("compensate", bool, True),
        ]
    )
    out["guard"] = ctl.get("guard", bool, PRESET_DEFAULTS[out["preset"]]["controller"]["guard"])
    ctl.done()
    return out


def read_timing(top: Table) -> tuple[float, float]:
    """[timing]: (dt_s, duration_s), seconds."""
    tim = top.table("timing")
    t = tim.read(
        [
            Field("dt_s", float, hi=1.0, lo=0.0, lo_open=True),
            Field("duration_s", float, hi=86400.0, lo=0.0, lo_open=True),
        ]
    )
    tim.done()
    return t["dt_s"], t["duration_s"]


def read_leader(top: Table) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """[leader]: initial pose (x_m, y_m, theta_rad) and command (v m/s, w rad/s)."""
    ld = top.table("leader")
    t = ld.read([Field("initial", float, length=3), Field("command", float, length=2)])
    ld.done()
    return t["initial"], t["command"]


def read_followers(top: Table, src: str) -> tuple[list[int], list[tuple[float, float, float]]]:
    """[[followers]]: ids (1..n in order) and initial poses."""
    fl = top.get("followers", list)
    if not fl:
        raise ConfigError(f"{src}: followers = []: must list at least one [[followers]] table")
    ids, inits = [], []
    for idx, f in enumerate(fl):
        ft = Table(src, f"followers[{idx}]", f)
        ids.append(ft.get("id", int, lo=1))
        inits.append(ft.get("initial", float, length=3))
        ft.done()
    if ids != list(range(1, len(ids) + 1)):
        raise ConfigError(f"{src}: followers ids = {ids}: must be 1..{len(ids)} in order")
    return ids, inits


def read_graph(top: Table, n: int, src: str) -> Graph:
    """[graph]: edges [i, j, a_ij] (i receives from j) and pins [i, a_i0] of n followers."""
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
        return Graph.from_edges(
            n,
            [(int(i), int(j), float(w)) for i, j, w in edges],
            [(int(i), float(w)) for i, w in pins],
        )
    except (GraphError, TypeError, ValueError) as exc:
        raise ConfigError(f"{src}: graph: {exc}") from None


def read_wind(top: Table) -> WindSpec:
    """[wind]: swarm_common.wind.WindSpec."""
    t = top.table("wind", required=False)
    w = WindSpec(**t.read(WIND))
    t.done()
    return w


def read_observer(top: Table, preset: str) -> tuple[ObserverParams, float | None]:
    """[observer]: the INESO/LESO gains and scheme (docs/paper.md §2), and the velocity-loop
    lag the prediction assumes, ``model_lag_s`` (s; 0: the paper's model), or None for
    ``"auto"`` (the default: the vehicle's own lag, which parse resolves once [vehicle] is
    read; docs/multicopter.md §3)."""
    ot = top.table("observer", required=False)
    od = ObserverParams()
    obs = ObserverParams(
        **ot.read(
            [
                Field("alpha", float, od.alpha, lo=0.0, lo_open=True),
                Field("zeta", float, od.zeta, lo=0.0, lo_open=True),
                Field("gamma", float, od.gamma, hi=1.0, lo=0.0, lo_open=True),
                Field("varsigma", float, od.varsigma, lo=0.0, lo_open=True),
                Field("lambda", float, od.lam, attr="lam", lo=0.0, lo_open=True),
                Field("beta", float, od.beta, lo=0.0),
                Field("chi", float, od.chi, lo=0.0),
                Field("eta", float, od.eta, hi=1.0, lo=0.0, lo_open=True),
                Field("kind", str, "ineso", choices=KINDS),
                Field(
                    "scheme", str, PRESET_DEFAULTS[preset]["observer"]["scheme"], choices=SCHEMES
                ),
                Field("inner_gain", str, "gamma_minus_1", choices=INNER_GAINS),
            ]
        )
    )
    lag = ot.get("model_lag_s", (float, int, str), "auto")
    ot.done()
    if isinstance(lag, str):
        if lag != "auto":
            raise ConfigError(
                f'{ot.src}: observer.model_lag_s = {lag!r}: must be "auto" (the vehicle\'s '
                "lag) or seconds in 0 .. 60 (0: the paper's model)"
            )
        return obs, None
    if isinstance(lag, bool) or not (math.isfinite(lag) and 0.0 <= lag <= 60.0):
        raise ConfigError(
            f'{ot.src}: observer.model_lag_s = {lag!r}: must be "auto" (the vehicle\'s lag) '
            "or seconds in 0 .. 60 (0: the paper's model)"
        )
    return obs, float(lag)


def learning_fields(preset: str) -> tuple[list[Field], list[Field]]:
    """The [learning] keys before and after the three weight matrices, with the preset's
    defaults."""
    ld = PRESET_DEFAULTS[preset]["learning"]
    first = [
        Field("optimizer", str, "paper_momentum", choices=OPTIMIZERS),
        Field("rho_critic", float, 0.1, lo=0.0),
        Field("rho_actor", float, 0.1, lo=0.0),
        Field("momentum_beta", float, 0.5, lo=0.0, hi=0.999),
        Field("normalized_gradient", bool, ld["normalized_gradient"]),
        Field("feedforward", str, ld["feedforward"], choices=FEEDFORWARDS),
        Field("features", str, ld["features"], choices=FEATURES),
        Field("probe_amplitude", float, tuple(ld["probe_amplitude"]), length=2, lo=0.0),
        Field("probe_decay_s", float, ld["probe_decay_s"], lo=0.0, lo_open=True),
        Field("init", str, ld["init"], choices=INITS),
        Field("enabled", bool, True, attr="learn"),
        Field("mu", float, 0.99, hi=1.0, lo=0.0, lo_open=True),
    ]
    then = [
        Field("actor_gain_scale", float, ld.get("actor_gain_scale", 1.0), lo=0.0, hi=1e3),
        Field("critic_scale", float, ld.get("critic_scale", 1.0), lo=0.0, hi=1e3),
        Field("critic", str, ld.get("critic", "gradient"), choices=CRITICS),
        Field("actor", str, ld.get("actor", "gradient"), choices=ACTORS),
        Field("actor_eps", float, ld.get("actor_eps", 1.0), lo=0.0, lo_open=True),
        Field("critic_eps", float, ld.get("critic_eps", 1.0), lo=0.0, lo_open=True),
        Field(
            "lstd_window_s", float, ld.get("lstd_window_s", 1.0), hi=3600.0, lo=0.0, lo_open=True
        ),
        Field("lstd_eps", float, ld.get("lstd_eps", 1e-4), lo=0.0, lo_open=True),
        Field("lstd_reg", float, ld.get("lstd_reg", 1e-3), lo=0.0),
        Field("lstd_offpolicy", bool, ld.get("lstd_offpolicy", False)),
        Field("lstd_min_excitation", float, ld.get("lstd_min_excitation", 0.0), lo=0.0, hi=1.0),
        Field("neighbour_cost", bool, ld.get("neighbour_cost", True)),
    ]
    return first, then


def read_learning(
    top: Table,
    preset: str,
    applied: str,
    graph: Graph,
    leader_command: tuple[float, float],
    n: int,
    dt_s: float,
    src: str,
) -> LearningConfig:
    """[learning]: the actor–critic options, and the combinations that cannot work."""
    lt = top.table("learning", required=False)
    first, then = learning_fields(preset)
    eye = {k: np.eye(k).tolist() for k in (2, 3)}
    learning = LearningConfig(
        applied=applied,
        **lt.read(first),
        state_weight=lt.matrix("state_weight", 3, eye[3]),
        input_weight=lt.matrix("input_weight", 2, eye[2]),
        neighbour_input_weight=lt.matrix("neighbour_input_weight", 2, eye[2]),
        **lt.read(then),
    )
    _check_learning(learning, lt, graph, leader_command, n, dt_s, src)
    lt.done()
    if np.any(np.linalg.eigvalsh(np.array(learning.input_weight)) <= 0):
        raise ConfigError(f"{src}: learning.input_weight: must be positive definite (R_ii⁻¹)")
    return learning


def _check_learning(
    learning: LearningConfig,
    lt: Table,
    graph: Graph,
    leader_command: tuple[float, float],
    n: int,
    dt_s: float,
    src: str,
) -> None:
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
        lp = LearnerParams(
            mu=learning.mu,
            s_ii=np.array(learning.state_weight),
            r_ii=np.array(learning.input_weight),
            features="body",
        )
        try:
            initial_policy(
                "own_value",
                graph.gain,
                *leader_command,
                np.zeros(n),
                lp,
                dt_s,
                learning.actor_gain_scale,
            )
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


def read_vehicle(top: Table) -> VehicleSpec:
    """[vehicle]: actuator limits, hover altitude, personality and SITL frame."""
    vt = top.table("vehicle", required=False)
    params = vt.get("params", dict, {})
    for name, value in params.items():
        if not (isinstance(value, int | float) and not isinstance(value, bool)
                and math.isfinite(value)):  # fmt: skip
            raise ConfigError(
                f"{vt.src}: vehicle.params.{name} = {value!r}: expected a finite number"
            )
    veh = VehicleSpec(
        params=tuple((str(n), float(v)) for n, v in params.items()),
        limits=VehicleLimits(**vt.read(VEHICLE_LIMITS)),
        **vt.read(
            [
                Field("altitude_m", float, 10.0, lo=0.0, lo_open=True),
                Field("personality", str, "ardupilot", choices=PERSONALITIES),
                Field("frame", str, "unicycle", choices=VEHICLE_FRAMES),
            ]
        ),
    )
    vt.done()
    if veh.frame == "unicycle":
        for key in MULTICOPTER_ONLY:
            if key in vt.data:
                raise ConfigError(
                    f'{vt.src}: vehicle.{key}: applies to frame = "multicopter" only (the '
                    "unicycle is the paper's plant: speed, yaw-rate limits and lag)"
                )
    return veh


def read_wire(top: Table) -> bool:
    """[wire] float32: the commands rounded to MAVLink's float32 in the simulation."""
    wt = top.table("wire", required=False)
    wire = wt.get("float32", bool, False)
    wt.done()
    return wire


def read_trials(top: Table) -> TrialsConfig:
    """[trials]: the seeded randomisation of ``reproduce``."""
    tt = top.table("trials", required=False)
    trials = TrialsConfig(**tt.read(TRIALS))
    tt.done()
    return trials


def read_formation(top: Table, n: int, src: str) -> FormationConfig:
    """[formation]: offsets δ_i (m, paper frame) of n followers, layers, separation radius."""
    fo = top.table("formation", required=False)
    offsets = fo.get("offsets", list, [])
    if offsets and (
        len(offsets) != n
        or not all(isinstance(o, list) and len(o) == 2 for o in offsets)
        or not all(
            isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
            for o in offsets
            for x in o
        )
    ):
        raise ConfigError(
            f"{src}: formation.offsets: must be {n} pairs [dx_m, dy_m] (one per follower)"
        )
    formation = FormationConfig(
        offsets=tuple((float(a), float(b)) for a, b in offsets),
        **fo.read(
            [
                Field("layers", int, 1, lo=1, hi=100),
                Field("layer_step_m", float, 0.0, lo=0.0, hi=100.0),
                Field("min_separation_m", float, 1.0, lo=0.0),
                Field("preset", str, "custom" if offsets else "none"),
                Field("frame", str, "world", choices=FORMATION_FRAMES),
            ]
        ),
    )
    fo.done()
    return formation


SAFETY = [
    Field("min_separation_m", float, 0.0, lo=0.0, hi=1000.0),
    Field("horizon_s", float, 0.5, lo=0.0, lo_open=True, hi=3600.0),
    Field("margin_m", float, 0.1, lo=0.0, hi=100.0),
    Field("lookahead_m", float, 0.2, lo=0.0, lo_open=True, hi=100.0),
    Field("range_m", float, 0.0, lo=0.0),
    Field("yaw_weight_m", float, 1.0, lo=0.0, lo_open=True, hi=1000.0),
]


def read_safety(top: Table) -> SafetyParams:
    """[safety]: the separation layer (docs/safety.md); min_separation_m = 0 turns it off."""
    st = top.table("safety", required=False)
    safety = SafetyParams(**st.read(SAFETY))
    st.done()
    return safety
