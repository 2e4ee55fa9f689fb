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
    home = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }
    limits = { max_speed_m_s = inf, max_yaw_rate_rad_s = inf, velocity_lag_s = 0.0 }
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

from __future__ import annotations

import ipaddress
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from swarm_common.vehicle import PERSONALITIES, VEHICLE_FRAMES, VehicleLimits
from swarm_common.wind import WIND_KINDS, WindSpec

CLOCKS = ("free", "realtime", "lockstep")  # "realtime" is the old name of "free"
WIND_EPOCHS = ("first_setpoint", "boot")
TLOG_TIMESTAMPS = ("wall", "sim")
SCHEMA_VERSION = 1


class ConfigError(ValueError):
    """A configuration value is unknown, missing or out of range (one-line message)."""


@dataclass(frozen=True)
class VehicleConfig:
    """One simulated vehicle. pose: paper frame (x_m east, y_m north, theta_rad ccw from east)."""

    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    personality: str = "ardupilot"
    frame: str = "multicopter"  # "multicopter" | "unicycle" (VEHICLE_FRAMES)
    wind: WindSpec = field(default_factory=lambda: WindSpec(kind="none"))
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    api_local_port: int | None = None
    api_remote_port: int | None = None
    api_remote_host: str | None = None  # None = SitlConfig.api_remote_host (the fleet's)
    signing_key: bytes | None = field(default=None, repr=False)  # None = the fleet key
    lockstep: bool | None = None  # None = the simulator's clock ("lockstep": opted in)

    def api_remote(self, index: int, cfg: SitlConfig) -> tuple[str, int]:
        """(host, port) vehicle ``index``'s API link sends to until a client becomes its peer:
        its own host / port if set, else the fleet's host and ``api_remote_port_base + index``."""
        host = self.api_remote_host if self.api_remote_host is not None else cfg.api_remote_host
        port = (
            self.api_remote_port
            if self.api_remote_port is not None
            else cfg.api_remote_port_base + index
        )
        return host, port

    def api_signing_key(self, fleet_key: bytes | None) -> bytes | None:
        """The key of this vehicle's API link: its own, else the fleet key (None = unsigned)."""
        return self.signing_key if self.signing_key is not None else fleet_key

    def opted_into_lockstep(self, clock: str) -> bool:
        """Whether this vehicle's client opted into lock-step (its own flag, else the clock)."""
        return self.lockstep if self.lockstep is not None else clock == "lockstep"


@dataclass(frozen=True)
class SitlConfig:
    """The whole simulator. See the module docstring for the meaning of every field."""

    vehicles: tuple[VehicleConfig, ...] = (VehicleConfig(),)
    dt_s: float = 0.005
    clock: str = "free"
    speed_factor: float = 1.0
    lockstep_timeout_s: float = 0.5
    lockstep_drop_after: int = 20
    wind_epoch: str = "first_setpoint"
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    host: str = "127.0.0.1"
    api_local_port_base: int = 14580
    api_remote_host: str = "127.0.0.1"
    api_remote_port_base: int = 14540
    gcs_enabled: bool = True
    gcs_local_port: int = 18570
    gcs_remote_host: str = "127.0.0.1"
    gcs_remote_port: int = 14550
    log_dir: str | None = None
    tlog_timestamps: str = "wall"
    signing_key: bytes | None = field(default=None, repr=False)
    signing_allow_unsigned: tuple[str, ...] = ("RADIO_STATUS",)
    max_ticks: int = 0
    start_barrier_s: float | None = None
    start_barrier_timeout_s: float = 60.0
    start_unix_s: float | None = None  # SYSTEM_TIME epoch; None = wall time at construction

    def __post_init__(self) -> None:
        validate(self)

    @property
    def count(self) -> int:
        return len(self.vehicles)

    @classmethod
    def fleet(
        cls,
        count: int,
        personality: str = "ardupilot",
        poses: list[tuple[float, float, float]] | None = None,
        wind: WindSpec | None = None,
        limits: VehicleLimits | None = None,
        frame: str = "multicopter",
        **kwargs: Any,
    ) -> SitlConfig:
        """N identical vehicles; default poses on a line 5 m apart along +x, heading east."""
        if not isinstance(count, int) or count < 1:
            raise ConfigError(f"sitl.count = {count!r}: expected an integer >= 1")
        poses = poses or [default_pose(i) for i in range(count)]
        if len(poses) != count:
            raise ConfigError(f"poses has {len(poses)} entries: expected count = {count}")
        vehicles = tuple(
            VehicleConfig(
                pose=tuple(float(a) for a in p),
                personality=personality,
                frame=frame,
                wind=wind or WindSpec(kind="none"),
                limits=limits or VehicleLimits(),
            )
            for p in poses
        )
        return cls(vehicles=vehicles, **kwargs)

    def with_overrides(
        self,
        count: int | None = None,
        personality: str | None = None,
        clock: str | None = None,
        speed_factor: float | None = None,
        log_dir: str | None = None,
        max_ticks: int | None = None,
    ) -> SitlConfig:
        """The CLI's overrides: --count extends (default poses) or truncates the vehicle list."""
        vehicles = list(self.vehicles)
        if count is not None:
            if count < 1:
                raise ConfigError(f"--count = {count!r}: expected an integer >= 1")
            template = vehicles[-1]
            while len(vehicles) < count:  # a vehicle's own signing key is never copied
                vehicles.append(
                    replace(template, pose=default_pose(len(vehicles)), signing_key=None)
                )
            vehicles = vehicles[:count]
        if personality is not None:
            vehicles = [replace(v, personality=personality) for v in vehicles]
        kw: dict[str, Any] = {"vehicles": tuple(vehicles)}
        if clock is not None:
            kw["clock"] = clock
        if speed_factor is not None:
            kw["speed_factor"] = speed_factor
        if log_dir is not None:
            kw["log_dir"] = log_dir or None
        if max_ticks is not None:
            kw["max_ticks"] = max_ticks
        return replace(self, **kw)


def default_pose(i: int) -> tuple[float, float, float]:
    """Vehicle i's default pose: 5 m apart along +x (east), heading east."""
    return (5.0 * i, 0.0, 0.0)


def _err(key: str, value: Any, allowed: str) -> ConfigError:
    return ConfigError(f"{key} = {value!r}: expected {allowed}")


def _check_choice(key: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise _err(key, value, "one of " + ", ".join(repr(c) for c in choices))


def _check_port(key: str, value: Any) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 65535:
        raise _err(key, value, "an integer port 0..65535")


def _check_host(key: str, value: Any) -> None:
    """An IPv4 address literal (the SITL's sockets are IPv4; a name would be resolved on
    every send)."""
    try:
        if not isinstance(value, str):
            raise TypeError
        ipaddress.IPv4Address(value)
    except (ipaddress.AddressValueError, ValueError, TypeError):
        raise _err(key, value, "an IPv4 address string such as '127.0.0.1'") from None


def validate(cfg: SitlConfig) -> None:
    """Raise ConfigError naming the first bad field."""
    if len(cfg.vehicles) < 1 or len(cfg.vehicles) > 250:
        raise _err("sitl.count", len(cfg.vehicles), "1..250 vehicles")
    if not (isinstance(cfg.dt_s, int | float) and 0.001 <= cfg.dt_s <= 1.0):
        raise _err("sitl.dt_s", cfg.dt_s, "a number of seconds in 0.001 .. 1.0")
    _check_choice("sitl.clock", cfg.clock, CLOCKS)
    _check_choice("sitl.wind_epoch", cfg.wind_epoch, WIND_EPOCHS)
    _check_choice("sitl.tlog_timestamps", cfg.tlog_timestamps, TLOG_TIMESTAMPS)
    if not (isinstance(cfg.speed_factor, int | float) and 0 < cfg.speed_factor <= 1000):
        raise _err("sitl.speed_factor", cfg.speed_factor, "a number in (0, 1000]")
    if not (isinstance(cfg.lockstep_timeout_s, int | float) and 0 < cfg.lockstep_timeout_s <= 60):
        raise _err("sitl.lockstep_timeout_s", cfg.lockstep_timeout_s, "seconds in (0, 60]")
    if not isinstance(cfg.lockstep_drop_after, int) or cfg.lockstep_drop_after < 0:
        raise _err("sitl.lockstep_drop_after", cfg.lockstep_drop_after, "an integer >= 0")
    if cfg.start_barrier_s is not None and not (
        isinstance(cfg.start_barrier_s, int | float) and 0 <= cfg.start_barrier_s < 1e6
    ):
        raise _err("sitl.start_barrier_s", cfg.start_barrier_s, "a time in s >= 0 (or < 0: off)")
    if not (
        isinstance(cfg.start_barrier_timeout_s, int | float) and cfg.start_barrier_timeout_s > 0
    ):
        raise _err("sitl.start_barrier_timeout_s", cfg.start_barrier_timeout_s, "> 0 s")
    if not isinstance(cfg.max_ticks, int) or cfg.max_ticks < 0:
        raise _err("sitl.max_ticks", cfg.max_ticks, "an integer >= 0 (0 = unlimited)")
    if not -90.0 <= cfg.home_lat_deg <= 90.0:
        raise _err("sitl.home.lat_deg", cfg.home_lat_deg, "degrees in -90 .. 90")
    if not -180.0 <= cfg.home_lon_deg <= 180.0:
        raise _err("sitl.home.lon_deg", cfg.home_lon_deg, "degrees in -180 .. 180")
    if not math.isfinite(cfg.home_alt_m):
        raise _err("sitl.home.alt_m", cfg.home_alt_m, "a finite altitude in metres")
    for key, port in (
        ("sitl.ports.api_local_base", cfg.api_local_port_base),
        ("sitl.ports.api_remote_base", cfg.api_remote_port_base),
        ("sitl.ports.gcs_local", cfg.gcs_local_port),
        ("sitl.ports.gcs_remote", cfg.gcs_remote_port),
    ):
        _check_port(key, port)
    for key, host in (
        ("sitl.ports.host", cfg.host),
        ("sitl.ports.api_remote_host", cfg.api_remote_host),
        ("sitl.ports.gcs_remote_host", cfg.gcs_remote_host),
    ):
        _check_host(key, host)
    n = len(cfg.vehicles)
    if cfg.api_local_port_base and cfg.api_local_port_base + n - 1 > 65535:
        raise _err("sitl.ports.api_local_base", cfg.api_local_port_base, f"<= {65536 - n}")
    if cfg.api_remote_port_base + n - 1 > 65535:
        raise _err("sitl.ports.api_remote_base", cfg.api_remote_port_base, f"<= {65536 - n}")
    _check_key("sitl.signing_key", cfg.signing_key)
    if (
        cfg.signing_key is None
        and cfg.gcs_enabled
        and any(v.signing_key is not None for v in cfg.vehicles)
    ):
        raise ConfigError(
            "sitl.signing_key: needed for the shared GCS link when vehicles have their own "
            "signing_key (or set sitl.ports.gcs = false)"
        )
    if cfg.signing_key is None and any(v.signing_key is not None for v in cfg.vehicles):
        for i, v in enumerate(cfg.vehicles):
            if v.signing_key is None:
                raise ConfigError(
                    f"sitl.vehicle[{i}].signing_key: missing while other vehicles sign (give "
                    "every vehicle a key, or set sitl.signing_key as the default)"
                )
    from sitl_sim.mav import message_id  # local import: keeps config light

    for name in cfg.signing_allow_unsigned:
        if message_id(name) is None:
            raise _err("sitl.signing_allow_unsigned", name, "MAVLink message names")
    for i, v in enumerate(cfg.vehicles):
        key = f"sitl.vehicle[{i}]"
        _check_choice(f"{key}.personality", v.personality, PERSONALITIES)
        _check_choice(f"{key}.frame", v.frame, VEHICLE_FRAMES)
        if v.frame == "rotorpy":
            _check_rotorpy(f"{key}.frame")
        if len(v.pose) != 3 or not all(math.isfinite(float(a)) for a in v.pose):
            raise _err(f"{key}.pose", v.pose, "[x_m, y_m, theta_rad], finite numbers")
        _check_choice(f"{key}.wind.kind", v.wind.kind, WIND_KINDS)
        lim = v.limits
        if not lim.max_speed_m_s > 0:
            raise _err(f"{key}.limits.max_speed_m_s", lim.max_speed_m_s, "> 0 (inf = none)")
        if not lim.max_yaw_rate_rad_s > 0:
            raise _err(
                f"{key}.limits.max_yaw_rate_rad_s", lim.max_yaw_rate_rad_s, "> 0 (inf = none)"
            )
        if not (math.isfinite(lim.velocity_lag_s) and lim.velocity_lag_s >= 0):
            raise _err(f"{key}.limits.velocity_lag_s", lim.velocity_lag_s, "seconds >= 0")
        if v.api_local_port is not None:
            _check_port(f"{key}.api_local_port", v.api_local_port)
        if v.api_remote_port is not None:
            _check_port(f"{key}.api_remote_port", v.api_remote_port)
        if v.api_remote_host is not None:
            _check_host(f"{key}.api_remote_host", v.api_remote_host)
        _check_key(f"{key}.signing_key", v.signing_key)


def _check_rotorpy(key: str) -> None:
    """frame = "rotorpy" needs the optional extra: say so in one line, before anything starts."""
    try:
        import swarm_common.rotorpy_plant  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"{key}: {exc}") from None


def _check_key(key: str, value: Any) -> None:
    """None or 32 bytes; the error never shows the value (it may be a real key)."""
    if value is None:
        return
    if not isinstance(value, bytes) or len(value) != 32:
        got = f"{len(value)} bytes" if isinstance(value, bytes) else type(value).__name__
        raise ConfigError(f"{key}: {got} (value not shown): expected 32 bytes (64 hex digits)")


# --------------------------------------------------------------------------- TOML loading

_TOP_KEYS = {
    "schema_version",
    "count",
    "personality",
    "frame",
    "dt_s",
    "clock",
    "speed_factor",
    "lockstep_timeout_s",
    "lockstep_drop_after",
    "wind_epoch",
    "log_dir",
    "tlog_timestamps",
    "signing_key",
    "signing_allow_unsigned",
    "max_ticks",
    "start_barrier_s",
    "start_barrier_timeout_s",
    "home",
    "limits",
    "wind",
    "ports",
    "vehicle",
}
_HOME_KEYS = {"lat_deg": "home_lat_deg", "lon_deg": "home_lon_deg", "alt_m": "home_alt_m"}
_PORT_KEYS = {
    "host": "host",
    "api_local_base": "api_local_port_base",
    "api_remote_host": "api_remote_host",
    "api_remote_base": "api_remote_port_base",
    "gcs": "gcs_enabled",
    "gcs_local": "gcs_local_port",
    "gcs_remote_host": "gcs_remote_host",
    "gcs_remote": "gcs_remote_port",
}
_VEHICLE_KEYS = {
    "pose",
    "lockstep",
    "frame",
    "personality",
    "wind",
    "limits",
    "api_local_port",
    "api_remote_port",
    "api_remote_host",
    "signing_key",
}


def _unknown(table: dict, allowed: set[str] | dict, prefix: str) -> None:
    for k in table:
        if k not in allowed:
            raise ConfigError(f"{prefix}.{k}: unknown key (allowed: {', '.join(sorted(allowed))})")


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _err(key, value, "a number")
    return float(value)


def _table(key: str, value: Any) -> dict:
    if not isinstance(value, dict):
        raise _err(key, value, "a table")
    return value


def _wind_spec(key: str, table: Any, base: WindSpec | None = None) -> WindSpec:
    table = _table(key, table)
    allowed = {f.name for f in fields(WindSpec)}
    _unknown(table, allowed, key)
    kw: dict[str, Any] = {}
    for k, val in table.items():
        if k == "kind":
            _check_choice(f"{key}.kind", val, WIND_KINDS)
            kw[k] = val
        elif k == "seed":
            if not isinstance(val, int) or isinstance(val, bool):
                raise _err(f"{key}.seed", val, "an integer")
            kw[k] = val
        elif k in ("length_m", "airspeed_m_s"):
            x = _number(f"{key}.{k}", val)
            if not x > 0:
                raise _err(f"{key}.{k}", val, "> 0")
            kw[k] = x
        else:
            if not (isinstance(val, list) and len(val) == 2):
                raise _err(f"{key}.{k}", val, "[channel 1 (m/s), channel 2 (rad/s)]")
            kw[k] = tuple(_number(f"{key}.{k}", x) for x in val)
    if base is None:
        return WindSpec(**{"kind": "none", **kw})
    return replace(base, **kw)


def _limits(key: str, table: Any, base: VehicleLimits | None = None) -> VehicleLimits:
    table = _table(key, table)
    allowed = {f.name for f in fields(VehicleLimits)}
    _unknown(table, allowed, key)
    kw = {k: _number(f"{key}.{k}", val) for k, val in table.items()}
    return replace(base or VehicleLimits(), **kw)


def _hex_key(key: str, text: Any) -> bytes:
    """64 hex digits -> 32 bytes (the error never shows the value)."""
    try:
        return bytes.fromhex(text)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{key}: not hex digits (value not shown): expected 64 hex digits"
        ) from None


def config_from_dict(doc: dict, source: str = "config") -> SitlConfig:
    """Build a SitlConfig from a parsed TOML document (uses only its ``sitl`` table)."""
    sitl = doc.get("sitl", {})
    sitl = _table("sitl", sitl)
    _unknown(sitl, _TOP_KEYS, "sitl")
    version = sitl.get("schema_version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise _err("sitl.schema_version", version, str(SCHEMA_VERSION))
    kw: dict[str, Any] = {}
    for k in ("dt_s", "speed_factor", "lockstep_timeout_s", "start_barrier_timeout_s"):
        if k in sitl:
            kw[k] = _number(f"sitl.{k}", sitl[k])
    if "start_barrier_s" in sitl:
        b = _number("sitl.start_barrier_s", sitl["start_barrier_s"])
        kw["start_barrier_s"] = None if b < 0 else b
    for k in ("lockstep_drop_after", "max_ticks"):
        if k in sitl:
            if not isinstance(sitl[k], int) or isinstance(sitl[k], bool):
                raise _err(f"sitl.{k}", sitl[k], "an integer")
            kw[k] = sitl[k]
    for k in ("clock", "wind_epoch", "tlog_timestamps"):
        if k in sitl:
            kw[k] = sitl[k]
    if "log_dir" in sitl:
        if not isinstance(sitl["log_dir"], str):
            raise _err("sitl.log_dir", sitl["log_dir"], "a path string")
        kw["log_dir"] = sitl["log_dir"] or None
    if sitl.get("signing_key"):
        kw["signing_key"] = _hex_key("sitl.signing_key", sitl["signing_key"])
    if "signing_allow_unsigned" in sitl:
        names = sitl["signing_allow_unsigned"]
        if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
            raise _err("sitl.signing_allow_unsigned", names, "a list of message names")
        kw["signing_allow_unsigned"] = tuple(names)
    if "home" in sitl:
        home = _table("sitl.home", sitl["home"])
        _unknown(home, _HOME_KEYS, "sitl.home")
        for k, attr in _HOME_KEYS.items():
            if k in home:
                kw[attr] = _number(f"sitl.home.{k}", home[k])
    if "ports" in sitl:
        ports = _table("sitl.ports", sitl["ports"])
        _unknown(ports, _PORT_KEYS, "sitl.ports")
        for k, attr in _PORT_KEYS.items():
            if k not in ports:
                continue
            val = ports[k]
            if k.endswith("host") and not isinstance(val, str):
                raise _err(f"sitl.ports.{k}", val, "an IP address string")
            if k == "gcs" and not isinstance(val, bool):
                raise _err("sitl.ports.gcs", val, "true or false")
            kw[attr] = val

    personality = sitl.get("personality", "ardupilot")
    _check_choice("sitl.personality", personality, PERSONALITIES)
    frame = sitl.get("frame", "multicopter")
    _check_choice("sitl.frame", frame, VEHICLE_FRAMES)
    wind = _wind_spec("sitl.wind", sitl["wind"]) if "wind" in sitl else WindSpec(kind="none")
    limits = _limits("sitl.limits", sitl["limits"]) if "limits" in sitl else VehicleLimits()
    vtables = sitl.get("vehicle", [])
    if not isinstance(vtables, list):
        raise _err("sitl.vehicle", vtables, "an array of tables [[sitl.vehicle]]")
    count = sitl.get("count", max(len(vtables), 1))
    if not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise _err("sitl.count", count, "an integer >= 1")
    if len(vtables) > count:
        n_tables = len(vtables)
        raise _err("sitl.count", count, f">= the number of [[sitl.vehicle]] tables ({n_tables})")
    vehicles = []
    for i in range(count):
        vt = _table(f"sitl.vehicle[{i}]", vtables[i]) if i < len(vtables) else {}
        key = f"sitl.vehicle[{i}]"
        _unknown(vt, _VEHICLE_KEYS, key)
        pose = vt.get("pose", default_pose(i))
        if not (isinstance(pose, list | tuple) and len(pose) == 3):
            raise _err(f"{key}.pose", pose, "[x_m, y_m, theta_rad]")
        pose = tuple(_number(f"{key}.pose", a) for a in pose)
        pers = vt.get("personality", personality)
        _check_choice(f"{key}.personality", pers, PERSONALITIES)
        vframe = vt.get("frame", frame)
        _check_choice(f"{key}.frame", vframe, VEHICLE_FRAMES)
        vwind = _wind_spec(f"{key}.wind", vt["wind"], wind) if "wind" in vt else wind
        vlim = _limits(f"{key}.limits", vt["limits"], limits) if "limits" in vt else limits
        vkw: dict[str, Any] = {}
        for k in ("api_local_port", "api_remote_port"):
            if k in vt:
                _check_port(f"{key}.{k}", vt[k])
                vkw[k] = vt[k]
        if "api_remote_host" in vt:
            _check_host(f"{key}.api_remote_host", vt["api_remote_host"])
            vkw["api_remote_host"] = vt["api_remote_host"]
        if "lockstep" in vt:
            if not isinstance(vt["lockstep"], bool):
                raise _err(f"{key}.lockstep", vt["lockstep"], "true or false")
            vkw["lockstep"] = vt["lockstep"]
        if vt.get("signing_key"):
            vkw["signing_key"] = _hex_key(f"{key}.signing_key", vt["signing_key"])
        vehicles.append(
            VehicleConfig(pose=pose, personality=pers, frame=vframe, wind=vwind, limits=vlim, **vkw)
        )
    kw["vehicles"] = tuple(vehicles)
    try:
        return SitlConfig(**kw)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # pragma: no cover - defensive
        raise ConfigError(f"{source}: {exc}") from None


def load_config(path: str | Path) -> SitlConfig:
    """Load the ``[sitl]`` table of a TOML file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r}: not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r}: invalid TOML ({exc})") from None
    return config_from_dict(doc, source=str(path))
