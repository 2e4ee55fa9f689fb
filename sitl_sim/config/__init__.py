"""SITL configuration: frozen dataclasses, built in Python or loaded from the ``[sitl]`` TOML table.

Python::

    cfg = SitlConfig.fleet(4, personality="px4", wind=WindSpec(kind="paper"))
    cfg = SitlConfig(vehicles=(VehicleConfig(pose=(0.0, 0.0, 0.0)),), clock="realtime")

TOML (a scenario file may hold other tables; only ``[sitl]`` is read, every key optional)::

    [sitl]
    schema_version = 1            # must be 1
    count = 4                     # vehicles; default len([[sitl.vehicle]]) or 1
    personality = "ardupilot"     # default of every vehicle: "ardupilot" | "px4"
    frame = "multicopter"         # default of every vehicle: "multicopter" | "unicycle" (the
                                  # paper's plant (5); its scenarios say so, see docs/sitl.md)
                                  # | "rotorpy" (a rigid-body quadrotor, extra swarm-ctl[rotorpy])
    dt_s = 0.005                  # plant / lock-step period T, 0.001 .. 1.0 s
    clock = "free"                # "free" (= "realtime") | "lockstep": the default of every
                                  # vehicle's lock-step opt-in (see "Clock" below)
    speed_factor = 1.0            # --speedup S: the wall-clock pace S x real time of every tick
                                  # no lock-step vehicle holds, > 0
    lockstep_timeout_s = 0.5      # wall time a lock-step tick waits for setpoints, > 0
    lockstep_drop_after = 20      # stop waiting for a vehicle after this many consecutive
                                  # timed-out ticks until it sends again (0 = never)
    wind_epoch = "first_setpoint" # "first_setpoint" | "boot": what wind index k = 0 means
    log_dir = ""                  # "" = no logs; else one .tlog per vehicle + plant.csv
    tlog_timestamps = "wall"      # "wall" (like MAVProxy) | "sim" (start time + sim time)
    signing_key = ""              # "" = no signing; else 64 hex digits (32-byte key)
    signing_allow_unsigned = ["RADIO_STATUS"]  # message names accepted unsigned
    max_ticks = 0                 # stop after this many ticks (0 = run until stopped)
    start_barrier_s = -1.0        # lock-step: at this simulated time hold the clock until
                                  # EVERY vehicle has sent a setpoint stamped for that tick
                                  # (a swarm's common start; < 0 = no barrier)
    start_barrier_timeout_s = 60.0  # wall time the barrier waits before giving up (counted)
    params = { FENCE_ENABLE = 1 } # autopilot parameters at boot, every vehicle (names of the
                                  # vehicle's personality, sitl_sim.personality); a vehicle's
                                  # own params table adds to and overrides these
    home = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }  # the local origin;
                                  # unset: the first vehicle's autopilot SITL home (SITL_HOME:
                                  # ArduPilot CMAC -35.363261, 149.165230, 584; PX4 as here)
    limits = { max_speed_m_s = inf, max_yaw_rate_rad_s = inf, velocity_lag_s = 0.0 }
                                  # + multicopter: max_accel_m_s2, max_jerk_m_s3 (inf = none),
                                  # drag_time_s = 3.0 (swarm_common.multicopter)
    wind = { kind = "none" }      # swarm_common.wind.WindSpec fields; default of every vehicle
    [sitl.ports]
    host = "127.0.0.1"            # address the SITL binds
    api_local_base = 14580        # vehicle i binds host:(api_local_base + i); 0 = OS-chosen
    api_remote_host = "127.0.0.1"
    api_remote_base = 14540       # vehicle i sends to api_remote_host:(api_remote_base + i)
    gcs = true                    # one shared GCS socket for all vehicles
    gcs_local = 18570             # 0 = OS-chosen
    gcs_remote_host = "127.0.0.1"
    gcs_remote = 14550
    [[sitl.vehicle]]              # optional, one table per vehicle, in order
    pose = [0.0, 0.0, 0.0]        # paper frame x_m (east), y_m (north), theta_rad (ccw from east)
    lockstep = false              # this vehicle's client opts into lock-step (default: clock)
    frame = "unicycle"            # overrides sitl.frame
    personality = "px4"
    wind = { kind = "constant", mean = [0.5, 0.0] }
    limits = { max_speed_m_s = 5.0 }
    api_local_port = 0            # overrides api_local_base + i
    api_remote_port = 14540       # overrides api_remote_base + i
    api_remote_host = "10.0.0.2"  # overrides sitl.ports.api_remote_host (this vehicle's agent
                                  # runs on another host); an IPv4 address
    params = { FENCE_RADIUS = 50 }  # this vehicle's boot parameters (over sitl.params)
    signing_key = "<64 hex>"      # this vehicle's API-link key (default: sitl.signing_key);
                                  # see swarm_common.keys for per-vehicle keys from one secret

Clock: the simulator free-runs at ``speed_factor`` x real time, as ArduPilot's SITL runs at
``--speedup``; no client can stall it. Lock-step is a contract a vehicle's client opts into
(``lockstep = true``, ``clock = "lockstep"`` for every vehicle, or PARAM_SET ``SIM_LOCKSTEP`` =
1 at run time): while such a vehicle is under velocity control the clock waits for its
setpoint stamped for the tick (sitl_sim.core). Both kinds at once: the opted-in vehicles hold
the clock, and while any other vehicle is armed the ticks also keep at most the S x real-time
pace, so a plain client's setpoint stream and timeouts stay meaningful.

Errors (unknown, missing or out-of-range keys) raise ``ConfigError`` with one line naming the
key, the value and what is allowed (signing keys: never the value).

Signing: vehicle i's API link verifies and signs with ``vehicle[i].signing_key`` if set, else
with ``signing_key`` (the fleet key). The shared GCS link always uses the fleet key, so per-vehicle
keys with the GCS link on need a fleet key too (else ``ConfigError``: the GCS port would take
unsigned commands). ``Sitl`` accepts a new API/GCS peer address only from a datagram that held a
correctly signed message when signing is on (an unsigned sender cannot divert the telemetry).
Keys are left out of ``repr()``.
"""

from sitl_sim.config.files import config_from_dict, load_config
from sitl_sim.config.model import (
    CLOCKS,
    SCHEMA_VERSION,
    SITL_HOME,
    TLOG_TIMESTAMPS,
    WIND_EPOCHS,
    SitlConfig,
    VehicleConfig,
    default_pose,
    validate,
)
from swarm_common.schema import ConfigError
from swarm_common.vehicle import PERSONALITIES, VEHICLE_FRAMES, VehicleLimits
from swarm_common.wind import WIND_KINDS, WindSpec

__all__ = [
    "CLOCKS",
    "PERSONALITIES",
    "SCHEMA_VERSION",
    "SITL_HOME",
    "TLOG_TIMESTAMPS",
    "VEHICLE_FRAMES",
    "WIND_EPOCHS",
    "WIND_KINDS",
    "ConfigError",
    "SitlConfig",
    "VehicleConfig",
    "VehicleLimits",
    "WindSpec",
    "config_from_dict",
    "default_pose",
    "load_config",
    "validate",
]
