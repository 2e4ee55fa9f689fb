"""Scenario configuration: TOML -> frozen dataclasses, with errors a person can act on.

Every table is checked against a schema (``swarm_common.schema``): an unknown key, a missing
key, a wrong type or an out-of-range value raises ``ConfigError`` naming the file, the key, the
value and what is allowed. ``[controller] preset`` ("policy_iteration", "corrected" or
"literal") supplies the defaults of every option that docs/paper.md §2/§4 discusses; any option
written explicitly overrides the preset (docs/learning.md says what each preset learns).

The package, by job: ``model`` (the dataclasses), ``presets``, ``sections`` (each table's keys
and checks), ``swarm`` (the [swarm] table and a launch's port ranges), ``hosts`` (the
[[hosts]] tables), ``parse`` (a document -> ``Scenario``), ``files`` (find, read, merge, write
TOML), ``params`` (a scenario -> the controller's parameters). Import from here.
"""

from swarm_common.schema import ConfigError
from swarm_common.vehicle import PERSONALITIES, VEHICLE_FRAMES, VehicleLimits
from swarm_common.wind import WIND_KINDS, WindSpec
from swarm_ctl.config.files import (
    CONFIG_DIR,
    DEFAULT_CONFIG,
    dump_toml,
    load,
    merge,
    read_toml,
    resolve,
)
from swarm_ctl.config.hosts import parse_hosts
from swarm_ctl.config.model import (
    OBSERVER_COMMANDS,
    SCHEMA_VERSION,
    ZENOH_FABRICS,
    FormationConfig,
    HostShare,
    LearningConfig,
    Scenario,
    SwarmConfig,
    TrialsConfig,
    VehicleSpec,
)
from swarm_ctl.config.params import controller_params, initial_weights
from swarm_ctl.config.parse import parse
from swarm_ctl.config.presets import PRESET_DEFAULTS, PRESETS
from swarm_ctl.config.swarm import check_ports, check_zenoh_keys

__all__ = [
    "CONFIG_DIR",
    "DEFAULT_CONFIG",
    "OBSERVER_COMMANDS",
    "PERSONALITIES",
    "PRESETS",
    "PRESET_DEFAULTS",
    "SCHEMA_VERSION",
    "VEHICLE_FRAMES",
    "WIND_KINDS",
    "ZENOH_FABRICS",
    "ConfigError",
    "FormationConfig",
    "HostShare",
    "LearningConfig",
    "Scenario",
    "SwarmConfig",
    "TrialsConfig",
    "VehicleLimits",
    "VehicleSpec",
    "WindSpec",
    "check_ports",
    "check_zenoh_keys",
    "controller_params",
    "dump_toml",
    "initial_weights",
    "load",
    "merge",
    "parse",
    "parse_hosts",
    "read_toml",
    "resolve",
]
