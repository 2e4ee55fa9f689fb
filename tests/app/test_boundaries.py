"""Architecture rules (docs/design.md §1): the core is pure numpy; the agent path never imports the
SITL (it must fly a real autopilot), the controller never imports Zenoh, and the dependency
between the two packages runs one way through the neutral layer ``swarm_common``
(``swarm_ctl`` -> ``swarm_common`` <- ``sitl_sim``)."""

from __future__ import annotations

import subprocess
import sys

import pytest


def modules_after(imports: str) -> set[str]:
    code = f"import sys\n{imports}\nprint(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def _has(mods: set[str], pkg: str) -> bool:
    return any(m == pkg or m.startswith(pkg + ".") for m in mods)


def test_core_imports_numpy_and_the_standard_library_only():
    mods = modules_after("import swarm_ctl.core.controller, swarm_ctl.core.graph")
    for bad in ("sitl_sim", "zenoh", "pymavlink", "matplotlib", "transports", "scipy"):
        assert not _has(mods, bad), bad


def test_neutral_layer_is_pure_and_imports_neither_side():
    mods = modules_after(
        "import swarm_common.model, swarm_common.vehicle, swarm_common.wind, "
        "swarm_common.frames, swarm_common.keys, swarm_common.schema"
    )
    assert "swarm_common.keys" in mods  # premise
    for bad in ("sitl_sim", "swarm_ctl", "zenoh", "pymavlink", "matplotlib", "transports"):
        assert not _has(mods, bad), bad


def test_agent_path_does_not_import_the_sitl():
    mods = modules_after(
        "import swarm_ctl.agent, swarm_ctl.cli, swarm_ctl.vehicle_link, swarm_common.keys, "
        "transports"
    )
    assert not _has(mods, "sitl_sim")
    assert "swarm_ctl.agent" in mods  # premise: the agent path was really imported


@pytest.mark.parametrize("entry", ["sitl_sim.cli", "sitl_sim.server", "sitl_sim.core"])
def test_sitl_does_not_import_swarm_ctl(entry):
    mods = modules_after(f"import {entry}")
    assert entry in mods  # premise
    assert not _has(mods, "swarm_ctl")


def test_reference_sim_and_sitl_share_one_plant_and_one_wind():
    from sitl_sim import config as sitl_config
    from swarm_common import model, vehicle, wind
    from swarm_ctl import config, sim

    assert vehicle.unicycle_step is model.unicycle_step
    assert sim.vehicle is vehicle
    assert sim.Wind is wind.Wind
    # the scenario's types are the plant's own (no mirrors to keep in step)
    assert config.WindSpec is wind.WindSpec is sitl_config.WindSpec
    assert config.VehicleLimits is vehicle.VehicleLimits is sitl_config.VehicleLimits
    assert config.PERSONALITIES is vehicle.PERSONALITIES is sitl_config.PERSONALITIES


def test_one_config_error_for_both_configs():
    from sitl_sim import config as sitl_config
    from swarm_common import schema
    from swarm_ctl import config

    assert config.ConfigError is sitl_config.ConfigError is schema.ConfigError


def test_the_scenario_schema_imports_no_transport():
    mods = modules_after("import swarm_ctl.config")
    assert "swarm_ctl.config.swarm" in mods  # premise: the [swarm] table's checks were imported
    for bad in ("transports", "zenoh", "swarm_ctl.hosts", "swarm_ctl.launch"):
        assert not _has(mods, bad), bad
