"""The SITL's configuration as values: ``VehicleConfig``, ``SitlConfig`` and ``validate``, run
by ``SitlConfig`` itself, so that a configuration built in Python is checked as a TOML one is
(the keys and their meaning: ``sitl_sim.config``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, cast

from swarm_common.schema import ConfigError, check_choice, check_ipv4, check_port, expected
from swarm_common.vehicle import PERSONALITIES, VEHICLE_FRAMES, VehicleLimits
from swarm_common.wind import WIND_KINDS, WindSpec

CLOCKS = ("free", "realtime", "lockstep")  # "realtime" is the old name of "free"
WIND_EPOCHS = ("first_setpoint", "boot")
TLOG_TIMESTAMPS = ("wall", "sim")
SCHEMA_VERSION = 1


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
    # autopilot parameters at boot (name, value), as a real vehicle's parameter file sets
    # them: names of the personality's own set (sitl_sim.personality), e.g. FENCE_ENABLE
    params: tuple[tuple[str, float], ...] = ()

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


# Where each autopilot's own SITL boots (lat deg, lon deg, alt m AMSL): ArduPilot's
# Tools/autotest/locations.txt CMAC (sim_vehicle.py's default -L), PX4's PX4_HOME_LAT /
# _LON / _ALT defaults (Tools/simulation/gz/... and sitl_run.sh): docs/sitl.md
SITL_HOME = {
    "ardupilot": (-35.363261, 149.165230, 584.0),
    "px4": (47.397742, 8.545594, 488.0),
}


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
    home_lat_deg: float | None = None  # None: the first vehicle's SITL home (SITL_HOME)
    home_lon_deg: float | None = None
    home_alt_m: float | None = None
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
                pose=cast(tuple[float, float, float], tuple(float(a) for a in p)),
                personality=personality,
                frame=frame,
                wind=wind or WindSpec(kind="none"),
                limits=limits or VehicleLimits(),
            )
            for p in poses
        )
        return cls(vehicles=vehicles, **kwargs)

    def home(self) -> tuple[float, float, float]:
        """The local frame's origin and the vehicles' boot home: (lat deg, lon deg, alt m
        AMSL), each as configured, else the first vehicle's personality's SITL home."""
        d = SITL_HOME[self.vehicles[0].personality]
        lat, lon, alt = self.home_lat_deg, self.home_lon_deg, self.home_alt_m
        return (d[0] if lat is None else lat, d[1] if lon is None else lon,
                d[2] if alt is None else alt)  # fmt: skip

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


def validate(cfg: SitlConfig) -> None:
    """Raise ConfigError naming the first bad field."""
    if len(cfg.vehicles) < 1 or len(cfg.vehicles) > 255:  # MAVLink sysids 1..255
        raise expected("sitl.count", len(cfg.vehicles), "1..255 vehicles")
    if not (isinstance(cfg.dt_s, int | float) and 0.001 <= cfg.dt_s <= 1.0):
        raise expected("sitl.dt_s", cfg.dt_s, "a number of seconds in 0.001 .. 1.0")
    check_choice("sitl.clock", cfg.clock, CLOCKS)
    check_choice("sitl.wind_epoch", cfg.wind_epoch, WIND_EPOCHS)
    check_choice("sitl.tlog_timestamps", cfg.tlog_timestamps, TLOG_TIMESTAMPS)
    if not (isinstance(cfg.speed_factor, int | float) and 0 < cfg.speed_factor <= 1000):
        raise expected("sitl.speed_factor", cfg.speed_factor, "a number in (0, 1000]")
    if not (isinstance(cfg.lockstep_timeout_s, int | float) and 0 < cfg.lockstep_timeout_s <= 60):
        raise expected("sitl.lockstep_timeout_s", cfg.lockstep_timeout_s, "seconds in (0, 60]")
    if not isinstance(cfg.lockstep_drop_after, int) or cfg.lockstep_drop_after < 0:
        raise expected("sitl.lockstep_drop_after", cfg.lockstep_drop_after, "an integer >= 0")
    if cfg.start_barrier_s is not None and not (
        isinstance(cfg.start_barrier_s, int | float) and 0 <= cfg.start_barrier_s < 1e6
    ):
        raise expected(
            "sitl.start_barrier_s", cfg.start_barrier_s, "a time in s >= 0 (or < 0: off)"
        )
    if not (
        isinstance(cfg.start_barrier_timeout_s, int | float) and cfg.start_barrier_timeout_s > 0
    ):
        raise expected("sitl.start_barrier_timeout_s", cfg.start_barrier_timeout_s, "> 0 s")
    if not isinstance(cfg.max_ticks, int) or cfg.max_ticks < 0:
        raise expected("sitl.max_ticks", cfg.max_ticks, "an integer >= 0 (0 = unlimited)")
    lat, lon, alt = cfg.home()
    if not -90.0 <= lat <= 90.0:
        raise expected("sitl.home.lat_deg", lat, "degrees in -90 .. 90")
    if not -180.0 <= lon <= 180.0:
        raise expected("sitl.home.lon_deg", lon, "degrees in -180 .. 180")
    if not math.isfinite(alt):
        raise expected("sitl.home.alt_m", alt, "a finite altitude in metres")
    for key, port in (
        ("sitl.ports.api_local_base", cfg.api_local_port_base),
        ("sitl.ports.api_remote_base", cfg.api_remote_port_base),
        ("sitl.ports.gcs_local", cfg.gcs_local_port),
        ("sitl.ports.gcs_remote", cfg.gcs_remote_port),
    ):
        check_port(key, port)
    for key, host in (
        ("sitl.ports.host", cfg.host),
        ("sitl.ports.api_remote_host", cfg.api_remote_host),
        ("sitl.ports.gcs_remote_host", cfg.gcs_remote_host),
    ):
        check_ipv4(key, host)
    n = len(cfg.vehicles)
    if cfg.api_local_port_base and cfg.api_local_port_base + n - 1 > 65535:
        raise expected("sitl.ports.api_local_base", cfg.api_local_port_base, f"<= {65536 - n}")
    if cfg.api_remote_port_base + n - 1 > 65535:
        raise expected("sitl.ports.api_remote_base", cfg.api_remote_port_base, f"<= {65536 - n}")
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
            raise expected("sitl.signing_allow_unsigned", name, "MAVLink message names")
    for i, v in enumerate(cfg.vehicles):
        key = f"sitl.vehicle[{i}]"
        check_choice(f"{key}.personality", v.personality, PERSONALITIES)
        check_choice(f"{key}.frame", v.frame, VEHICLE_FRAMES)
        if v.frame == "rotorpy":
            _check_rotorpy(f"{key}.frame")
        if len(v.pose) != 3 or not all(math.isfinite(float(a)) for a in v.pose):
            raise expected(f"{key}.pose", v.pose, "[x_m, y_m, theta_rad], finite numbers")
        check_choice(f"{key}.wind.kind", v.wind.kind, WIND_KINDS)
        lim = v.limits
        if not lim.max_speed_m_s > 0:
            raise expected(f"{key}.limits.max_speed_m_s", lim.max_speed_m_s, "> 0 (inf = none)")
        if not lim.max_yaw_rate_rad_s > 0:
            raise expected(
                f"{key}.limits.max_yaw_rate_rad_s", lim.max_yaw_rate_rad_s, "> 0 (inf = none)"
            )
        if not (math.isfinite(lim.velocity_lag_s) and lim.velocity_lag_s >= 0):
            raise expected(f"{key}.limits.velocity_lag_s", lim.velocity_lag_s, "seconds >= 0")
        for name in ("max_accel_m_s2", "max_jerk_m_s3"):
            if not getattr(lim, name) > 0:
                raise expected(f"{key}.limits.{name}", getattr(lim, name), "> 0 (inf = none)")
        if not (math.isfinite(lim.drag_time_s) and lim.drag_time_s > 0):
            raise expected(f"{key}.limits.drag_time_s", lim.drag_time_s, "seconds > 0")
        if v.api_local_port is not None:
            check_port(f"{key}.api_local_port", v.api_local_port)
        if v.api_remote_port is not None:
            check_port(f"{key}.api_remote_port", v.api_remote_port)
        if v.api_remote_host is not None:
            check_ipv4(f"{key}.api_remote_host", v.api_remote_host)
        _check_key(f"{key}.signing_key", v.signing_key)
        _check_params(f"{key}.params", v)


def _check_params(key: str, v: VehicleConfig) -> None:
    """Each boot parameter is one of the personality's, with a finite number."""
    from sitl_sim.personality import PERSONALITY  # local import: keeps config light

    known = PERSONALITY[v.personality].params
    for name, value in v.params:
        if name not in known or name.startswith("SIM_"):  # the SIM_* ones: [sitl] keys
            raise ConfigError(
                f"{key}.{name}: not a {v.personality} autopilot parameter of this SITL (one "
                f"of {', '.join(n for n in known if not n.startswith('SIM_'))})"
            )
        if not (isinstance(value, int | float) and math.isfinite(value)):
            raise expected(f"{key}.{name}", value, "a finite number")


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
