"""A checked TOML document -> ``Scenario``: the tables in a fixed order (so that the first
mistake reported does not depend on the file's order), then what spans tables."""

from __future__ import annotations

from dataclasses import replace

from swarm_common.autopilot_limits import resolve_limits
from swarm_common.schema import ConfigError, Table
from swarm_ctl.config import sections as s
from swarm_ctl.config.hosts import parse_hosts
from swarm_ctl.config.model import SCHEMA_VERSION, Scenario, VehicleSpec
from swarm_ctl.config.swarm import read_swarm


def parse(data: dict, src: str = "<config>") -> Scenario:
    """Validate a parsed TOML document and build the Scenario."""
    top = Table(src, "", data)
    ver = top.get("schema_version", int)
    if ver != SCHEMA_VERSION:
        raise ConfigError(f"{src}: schema_version = {ver!r}: must be {SCHEMA_VERSION}")
    name = top.get("name", str)
    description = top.get("description", str, "")
    ctl = s.read_controller(top)
    dt_s, duration_s = s.read_timing(top)
    leader_initial, leader_command = s.read_leader(top)
    ids, inits = s.read_followers(top, src)
    graph = s.read_graph(top, len(ids), src)
    wind = s.read_wind(top)
    observer, model_lag_s = s.read_observer(top, ctl["preset"])
    learning = s.read_learning(
        top, ctl["preset"], ctl["applied"], graph, leader_command, len(ids), dt_s, src
    )
    vehicle = s.read_vehicle(top)
    if model_lag_s is None:
        model_lag_s = assumed_lag_s(vehicle)
    observer = replace(observer, model_lag_s=model_lag_s)
    if observer.model_lag_s > 0.0:
        observer = replace(observer, model_frame=vehicle.frame)
    if observer.model_lag_s > 0.0 and vehicle.frame == "multicopter":
        # the velocity loop's shaping as the autopilot's parameters set it (docs/multicopter.md)
        lim = resolve_limits(vehicle.personality, vehicle.limits)
        observer = replace(observer, model_accel_m_s2=lim.max_accel_m_s2,
                           model_jerk_m_s3=lim.max_jerk_m_s3)  # fmt: skip
    wire = s.read_wire(top)
    trials = s.read_trials(top)
    swarm = read_swarm(top, name, src)
    formation = s.read_formation(top, len(ids), src)
    safety = s.read_safety(top)
    extra = {}
    for key in ("sitl", "hosts"):
        if key in data:
            top.used.add(key)
            extra[key] = data[key]
    top.done()
    hosts = parse_hosts(extra["hosts"], len(ids) + 1, swarm, src) if "hosts" in extra else ()
    return Scenario(
        name=name,
        description=description,
        preset=ctl["preset"],
        dt_s=dt_s,
        duration_s=duration_s,
        leader_initial=leader_initial,
        leader_command=leader_command,
        follower_ids=tuple(ids),
        follower_initial=tuple(inits),
        graph=graph,
        wind=wind,
        observer=observer,
        compensate=ctl["compensate"],
        guard=ctl["guard"],
        learning=learning,
        vehicle=vehicle,
        wire_float32=wire,
        trials=trials,
        swarm=swarm,
        formation=formation,
        kanayama_gains=ctl["kanayama_gains"],
        source=src,
        extra=extra,
        hosts=hosts,
        safety=safety,
    )


def assumed_lag_s(vehicle: VehicleSpec) -> float:
    """``[observer] model_lag_s = "auto"``: the velocity-loop lag (s) the vehicle is configured
    with: ``velocity_lag_s`` where given; else, in the multicopter frame, the lag the
    personality's autopilot parameters set (ATC_INPUT_TC, MPC_XY_VEL_*_ACC; what the SITL
    flies); else 0 (the paper's unicycle, whose model is then the paper's, bit for bit). The
    rotorpy frame's lag is the library's controller, not a parameter: 0 unless configured."""
    if vehicle.limits.velocity_lag_s > 0.0 or vehicle.frame != "multicopter":
        return vehicle.limits.velocity_lag_s
    return resolve_limits(vehicle.personality, vehicle.limits).velocity_lag_s
