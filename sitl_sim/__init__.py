"""sitl_sim: a MAVLink 2 SITL for N vehicles (ArduPilot and PX4 personalities).

The plant (the paper's unicycle) and the wind models live in the neutral layer
``swarm_common``; sitl_sim never imports ``swarm_ctl``. The SITL API is loaded lazily:
``from sitl_sim import Sitl, SitlConfig, SitlCore, VehicleConfig, load_config``.
"""

_LAZY = {
    "Sitl": "sitl_sim.server",
    "SitlCore": "sitl_sim.core",
    "SitlConfig": "sitl_sim.config",
    "VehicleConfig": "sitl_sim.config",
    "ConfigError": "sitl_sim.config",
    "load_config": "sitl_sim.config",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sitl_sim' has no attribute {name!r}")
