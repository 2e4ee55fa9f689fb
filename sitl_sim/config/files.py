"""The ``[sitl]`` TOML table -> ``SitlConfig`` (every key: ``sitl_sim.config``): types and
unknown keys here, ranges in ``SitlConfig``'s own ``validate``."""

from __future__ import annotations

import tomllib
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from sitl_sim.config.model import SCHEMA_VERSION, SitlConfig, VehicleConfig, default_pose
from swarm_common.schema import (
    ConfigError,
    as_table,
    check_choice,
    check_ipv4,
    check_port,
    expected,
    number,
    reject_unknown,
)
from swarm_common.vehicle import PERSONALITIES, VEHICLE_FRAMES, VehicleLimits
from swarm_common.wind import WIND_KINDS, WindSpec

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
    "params",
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
    "params",
}


def _wind_spec(key: str, table: Any, base: WindSpec | None = None) -> WindSpec:
    table = as_table(key, table)
    allowed = {f.name for f in fields(WindSpec)}
    reject_unknown(table, sorted(allowed), key)
    kw: dict[str, Any] = {}
    for k, val in table.items():
        if k == "kind":
            check_choice(f"{key}.kind", val, WIND_KINDS)
            kw[k] = val
        elif k == "seed":
            if not isinstance(val, int) or isinstance(val, bool):
                raise expected(f"{key}.seed", val, "an integer")
            kw[k] = val
        elif k in ("length_m", "airspeed_m_s"):
            x = number(f"{key}.{k}", val)
            if not x > 0:
                raise expected(f"{key}.{k}", val, "> 0")
            kw[k] = x
        else:
            if not (isinstance(val, list) and len(val) == 2):
                raise expected(f"{key}.{k}", val, "[channel 1 (m/s), channel 2 (rad/s)]")
            kw[k] = tuple(number(f"{key}.{k}", x) for x in val)
    if base is None:
        return WindSpec(**{"kind": "none", **kw})
    return replace(base, **kw)


def _limits(key: str, table: Any, base: VehicleLimits | None = None) -> VehicleLimits:
    table = as_table(key, table)
    allowed = {f.name for f in fields(VehicleLimits)}
    reject_unknown(table, sorted(allowed), key)
    kw = {k: number(f"{key}.{k}", val) for k, val in table.items()}
    return replace(base or VehicleLimits(), **kw)


def _hex_key(key: str, text: Any) -> bytes:
    """64 hex digits -> 32 bytes (the error never shows the value)."""
    try:
        return bytes.fromhex(text)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{key}: not hex digits (value not shown): expected 64 hex digits"
        ) from None


def _params(key: str, table: Any) -> dict[str, float]:
    """A ``params = { NAME = value }`` table: autopilot parameters at boot (names checked
    against the vehicle's personality by ``validate``)."""
    table = as_table(key, table)
    return {str(name): number(f"{key}.{name}", value) for name, value in table.items()}


def config_from_dict(doc: dict, source: str = "config") -> SitlConfig:
    """Build a SitlConfig from a parsed TOML document (uses only its ``sitl`` table)."""
    sitl = doc.get("sitl", {})
    sitl = as_table("sitl", sitl)
    reject_unknown(sitl, sorted(_TOP_KEYS), "sitl")
    version = sitl.get("schema_version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise expected("sitl.schema_version", version, str(SCHEMA_VERSION))
    kw = _fleet_keys(sitl)
    kw["vehicles"] = _vehicles(sitl)
    try:
        return SitlConfig(**kw)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # pragma: no cover - defensive
        raise ConfigError(f"{source}: {exc}") from None


def _fleet_keys(sitl: dict) -> dict[str, Any]:
    """The [sitl] table's fleet-wide keys, typed, as ``SitlConfig`` keyword arguments."""
    kw: dict[str, Any] = {}
    for k in ("dt_s", "speed_factor", "lockstep_timeout_s", "start_barrier_timeout_s"):
        if k in sitl:
            kw[k] = number(f"sitl.{k}", sitl[k])
    if "start_barrier_s" in sitl:
        b = number("sitl.start_barrier_s", sitl["start_barrier_s"])
        kw["start_barrier_s"] = None if b < 0 else b
    for k in ("lockstep_drop_after", "max_ticks"):
        if k in sitl:
            if not isinstance(sitl[k], int) or isinstance(sitl[k], bool):
                raise expected(f"sitl.{k}", sitl[k], "an integer")
            kw[k] = sitl[k]
    for k in ("clock", "wind_epoch", "tlog_timestamps"):
        if k in sitl:
            kw[k] = sitl[k]
    if "log_dir" in sitl:
        if not isinstance(sitl["log_dir"], str):
            raise expected("sitl.log_dir", sitl["log_dir"], "a path string")
        kw["log_dir"] = sitl["log_dir"] or None
    if sitl.get("signing_key"):
        kw["signing_key"] = _hex_key("sitl.signing_key", sitl["signing_key"])
    if "signing_allow_unsigned" in sitl:
        names = sitl["signing_allow_unsigned"]
        if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
            raise expected("sitl.signing_allow_unsigned", names, "a list of message names")
        kw["signing_allow_unsigned"] = tuple(names)
    if "home" in sitl:
        home = as_table("sitl.home", sitl["home"])
        reject_unknown(home, sorted(_HOME_KEYS), "sitl.home")
        for k, attr in _HOME_KEYS.items():
            if k in home:
                kw[attr] = number(f"sitl.home.{k}", home[k])
    if "ports" in sitl:
        ports = as_table("sitl.ports", sitl["ports"])
        reject_unknown(ports, sorted(_PORT_KEYS), "sitl.ports")
        for k, attr in _PORT_KEYS.items():
            if k not in ports:
                continue
            val = ports[k]
            if k.endswith("host") and not isinstance(val, str):
                raise expected(f"sitl.ports.{k}", val, "an IP address string")
            if k == "gcs" and not isinstance(val, bool):
                raise expected("sitl.ports.gcs", val, "true or false")
            kw[attr] = val
    return kw


def _vehicles(sitl: dict) -> tuple[VehicleConfig, ...]:
    """The vehicles: ``count`` of them, each from its [[sitl.vehicle]] table (if any) over
    the fleet's defaults (personality, frame, wind, limits)."""
    personality = sitl.get("personality", "ardupilot")
    check_choice("sitl.personality", personality, PERSONALITIES)
    frame = sitl.get("frame", "multicopter")
    check_choice("sitl.frame", frame, VEHICLE_FRAMES)
    wind = _wind_spec("sitl.wind", sitl["wind"]) if "wind" in sitl else WindSpec(kind="none")
    limits = _limits("sitl.limits", sitl["limits"]) if "limits" in sitl else VehicleLimits()
    params = _params("sitl.params", sitl.get("params", {}))
    vtables = sitl.get("vehicle", [])
    if not isinstance(vtables, list):
        raise expected("sitl.vehicle", vtables, "an array of tables [[sitl.vehicle]]")
    count = sitl.get("count", max(len(vtables), 1))
    if not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise expected("sitl.count", count, "an integer >= 1")
    if len(vtables) > count:
        n_tables = len(vtables)
        raise expected(
            "sitl.count", count, f">= the number of [[sitl.vehicle]] tables ({n_tables})"
        )
    vehicles = []
    for i in range(count):
        vt = as_table(f"sitl.vehicle[{i}]", vtables[i]) if i < len(vtables) else {}
        vehicles.append(_vehicle(i, vt, personality, frame, wind, limits, params))
    return tuple(vehicles)


def _vehicle(
    i: int,
    vt: dict,
    personality: str,
    frame: str,
    wind: WindSpec,
    limits: VehicleLimits,
    params: dict[str, float],
) -> VehicleConfig:
    """Vehicle ``i`` from its table ``vt`` (empty: every default)."""
    key = f"sitl.vehicle[{i}]"
    reject_unknown(vt, sorted(_VEHICLE_KEYS), key)
    pose = vt.get("pose", default_pose(i))
    if not (isinstance(pose, list | tuple) and len(pose) == 3):
        raise expected(f"{key}.pose", pose, "[x_m, y_m, theta_rad]")
    pose = tuple(number(f"{key}.pose", a) for a in pose)
    pers = vt.get("personality", personality)
    check_choice(f"{key}.personality", pers, PERSONALITIES)
    vframe = vt.get("frame", frame)
    check_choice(f"{key}.frame", vframe, VEHICLE_FRAMES)
    vwind = _wind_spec(f"{key}.wind", vt["wind"], wind) if "wind" in vt else wind
    vlim = _limits(f"{key}.limits", vt["limits"], limits) if "limits" in vt else limits
    vkw: dict[str, Any] = {}
    for k in ("api_local_port", "api_remote_port"):
        if k in vt:
            check_port(f"{key}.{k}", vt[k])
            vkw[k] = vt[k]
    if "api_remote_host" in vt:
        check_ipv4(f"{key}.api_remote_host", vt["api_remote_host"])
        vkw["api_remote_host"] = vt["api_remote_host"]
    if "lockstep" in vt:
        if not isinstance(vt["lockstep"], bool):
            raise expected(f"{key}.lockstep", vt["lockstep"], "true or false")
        vkw["lockstep"] = vt["lockstep"]
    if vt.get("signing_key"):
        vkw["signing_key"] = _hex_key(f"{key}.signing_key", vt["signing_key"])
    vparams = {**params, **_params(f"{key}.params", vt.get("params", {}))}
    if vparams:
        vkw["params"] = tuple(vparams.items())
    return VehicleConfig(pose=pose, personality=pers, frame=vframe, wind=vwind, limits=vlim, **vkw)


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
