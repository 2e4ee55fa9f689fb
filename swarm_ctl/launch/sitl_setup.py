"""The SITL of a launch: its ``[sitl]`` table (vehicle i = agent i, lock-step or real time,
ports, the start barrier, signing keys) and the set-up timing it must allow for."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path

from swarm_ctl import config, hosts
from swarm_ctl.config import ConfigError, Scenario

CLIMB_RATE_M_S = {"ardupilot": 2.5, "px4": 1.5}  # the SITL's default WPNAV_SPEED_UP, MPC_TKO_SPEED
# lock-step: how much longer than the neighbour wait the SITL waits for a vehicle's answer
# (wall s): the agent's own turn after its wait (the step, the send, a busy machine's delays)
LOCKSTEP_TURN_S = 1.0


def min_start_s(sc: Scenario) -> float:
    """Simulated time the setup needs before the common start: connect and arm (~2 s), climb to
    the altitude at the personality's takeoff rate, 1 s to settle in hover."""
    top = float(sc.altitudes().max())  # the highest formation layer climbs longest
    return 2.0 + top / CLIMB_RATE_M_S[sc.vehicle.personality] + 1.0


def setup_pace(sc: Scenario) -> float:
    """The lock-step SITL's pace during the setup (× real time): swarm.setup_speed_factor up to
    8 vehicles, then slower in proportion (16 vehicles: half), so that a large fleet setting up
    at once on few cores still hovers before the clock reaches swarm.start_s (where the start
    barrier holds it, freezing any vehicle still climbing; docs/scale.md, "Start-up that
    scales")."""
    return sc.swarm.setup_speed_factor * min(1.0, 8.0 / (sc.n + 1))


def sitl_config(sc: Scenario, log_dir: Path, realtime: bool) -> dict:
    """The [sitl] table for this scenario: vehicle i = agent i (0 the windless leader)."""
    wind = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(sc.wind).items()}
    v = sc.vehicle
    limits = asdict(v.limits)
    vehicles = [
        {
            "pose": list(sc.leader_initial),
            "personality": v.personality,
            "frame": v.frame,
            "wind": {"kind": "none"},
            "limits": limits,
        }
    ]
    vehicles += [
        {
            "pose": list(p),
            "personality": v.personality,
            "frame": v.frame,
            "wind": wind,
            "limits": limits,
        }
        for p in sc.follower_initial
    ]
    if v.params:  # the autopilots' boot parameters (e.g. a geofence), every vehicle
        for vt in vehicles:
            vt["params"] = dict(v.params)
    sw = sc.swarm
    # a swarm split over hosts: the SITL binds its host's address and vehicle i sends to the
    # host of agent i (all on 127.0.0.1 otherwise)
    here = hosts.sitl_address(sc)
    remote = [hosts.agent_address(sc, i) for i in range(sc.n + 1)]
    if len(set(remote)) > 1:
        for vt, addr in zip(vehicles, remote, strict=True):
            vt["api_remote_host"] = addr
    table = {
        "schema_version": 1,
        "dt_s": sc.dt_s,
        "clock": "realtime" if realtime else "lockstep",
        "speed_factor": 1.0 if realtime else setup_pace(sc),
        # a live agent answers once its neighbours' states are in (it waits for them up to
        # swarm.neighbour_wait_s) and its step is done: a tick given up on sooner makes a
        # neighbour's delay cost a live agent its own tick (docs/findings.md). A dead agent
        # costs 3 timed-out ticks, then its vehicle is no longer waited for (its failsafe
        # stops it)
        "lockstep_timeout_s": sw.neighbour_wait_s + LOCKSTEP_TURN_S,
        "lockstep_drop_after": 3,
        "wind_epoch": "first_setpoint",
        "log_dir": str(log_dir),
        "tlog_timestamps": "sim",
        "start_barrier_s": sw.start_s,
        # the barrier is a last resort: every agent gives up on its own set-up steps first
        # (swarm.setup_timeout_s each) and the launcher reports it; a barrier that timed out
        # before a slow agent (a busy machine) arrived would start the swarm without it
        "start_barrier_timeout_s": 2.0 * sw.setup_timeout_s + 1.0 * (sc.n + 1),
        "ports": {
            "host": here,
            "api_local_base": sw.sitl_port_base,
            "api_remote_host": remote[0],
            "api_remote_base": sw.api_port_base,
            "gcs": True,
            "gcs_local": 0,
            "gcs_remote_host": here,
            "gcs_remote": sw.gcs_port,
        },
        "vehicle": vehicles,
    }
    return {"sitl": table}


def write_sitl_toml(sc: Scenario, out: Path, realtime: bool, runs_sitl: bool) -> None:
    """``OUT/sitl.toml`` (owner-readable only: it may hold signing keys) where the SITL runs;
    with ``swarm.signing_secret_file`` every vehicle's key derived from the swarm secret."""
    sitl_doc = sitl_config(sc, out / "sitl", realtime)
    if sc.swarm.signing_secret_file:
        from swarm_common import keys

        try:
            secret = keys.load_secret(sc.swarm.signing_secret_file)
        except (keys.SigningKeyError, OSError) as exc:
            raise ConfigError(f"swarm.signing_secret_file: {exc}") from None
        sitl_doc["sitl"]["signing_key"] = keys.gcs_key(secret).hex()
        for i, v in enumerate(sitl_doc["sitl"]["vehicle"]):
            v["signing_key"] = keys.vehicle_key(secret, i + 1).hex()
    if v_params := sc.vehicle.params:  # names the SITL knows, before anything starts
        from sitl_sim.config import config_from_dict  # the launcher's, not the agent's path

        try:
            config_from_dict(sitl_doc)
        except ConfigError as exc:
            names = ", ".join(n for n, _ in v_params)
            raise ConfigError(f"vehicle.params ({names}): {exc}") from None
    if runs_sitl:
        sitl_path = out / "sitl.toml"
        sitl_path.touch(mode=0o600)
        os.chmod(sitl_path, 0o600)
        sitl_path.write_text(config.dump_toml(sitl_doc))
