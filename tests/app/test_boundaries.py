"""Architecture rules (docs/design.md §1): the core is pure numpy; the agent path never imports the
SITL (it must fly a real autopilot), and the controller never imports Zenoh."""

from __future__ import annotations

import subprocess
import sys


def modules_after(imports: str) -> set[str]:
    code = f"import sys\n{imports}\nprint(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_core_imports_numpy_and_the_standard_library_only():
    mods = modules_after("import swarm_ctl.core.controller, swarm_ctl.core.graph")
    for bad in ("sitl_sim", "zenoh", "pymavlink", "matplotlib", "transports", "scipy"):
        assert not any(m == bad or m.startswith(bad + ".") for m in mods), bad


def test_agent_path_does_not_import_the_sitl():
    mods = modules_after(
        "import swarm_ctl.agent, swarm_ctl.cli, swarm_ctl.vehicle_link, swarm_ctl.keys, transports"
    )
    assert not any(m == "sitl_sim" or m.startswith("sitl_sim.") for m in mods)
    assert "swarm_ctl.agent" in mods  # premise: the agent path was really imported


def test_sitl_plant_uses_the_core_model():
    from sitl_sim import vehicle
    from swarm_ctl.core import model

    assert vehicle.unicycle_step is model.unicycle_step


def test_scenario_wind_mirrors_the_plants_wind_spec():
    """config.WindConfig mirrors sitl_sim.wind.WindSpec (the agent path may not import the
    SITL); this pins the two against drifting apart."""
    from dataclasses import fields

    from sitl_sim import wind
    from swarm_ctl import config

    assert [f.name for f in fields(config.WindConfig)] == [f.name for f in fields(wind.WindSpec)]
    assert config.WIND_KINDS == wind.WIND_KINDS
    assert config.WindConfig() == config.WindConfig(**vars(wind.WindSpec()))
