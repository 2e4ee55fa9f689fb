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


PACKAGES = ("swarm_ctl", "sitl_sim", "swarm_common", "transports")


def import_graph(root) -> dict[str, set[str]]:
    """Module -> the modules of PACKAGES it imports (anywhere in it, functions included; not
    under ``if TYPE_CHECKING``; a package's ``__init__`` re-exporting its own modules aside)."""
    import ast

    mods = {}
    for p in root.rglob("*.py"):
        rel = p.relative_to(root)
        if rel.parts[0] in PACKAGES:
            mods[".".join(rel.with_suffix("").parts).removesuffix(".__init__")] = p

    def owner(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for m, p in mods.items():
        tree = ast.parse(p.read_text())
        hidden = {id(x) for n in ast.walk(tree) if isinstance(n, ast.If)
                  and "TYPE_CHECKING" in ast.unparse(n.test) for x in ast.walk(n)}  # fmt: skip
        targets = set()
        for n in ast.walk(tree):
            if id(n) in hidden:
                continue
            if isinstance(n, ast.Import):
                targets |= {owner(a.name) for a in n.names}
            elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                targets |= {owner(f"{n.module}.{a.name}") or owner(n.module) for a in n.names}
        graph[m] = {t for t in targets if t and t != m and not t.startswith(m + ".")}
    return graph


def test_no_import_cycle_between_modules():
    from pathlib import Path

    graph = import_graph(Path(__file__).resolve().parents[2])
    assert "swarm_ctl.config.parse" in graph["swarm_ctl.config"] | graph["swarm_ctl.config.files"]
    seen: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(m: str, path: list[str]) -> None:
        seen[m] = 1
        for t in sorted(graph[m]):
            assert seen.get(t) != 1, "import cycle: " + " -> ".join([*path, m, t])
            if t not in seen:
                visit(t, [*path, m])
        seen[m] = 2

    for m in sorted(graph):
        if m not in seen:
            visit(m, [])


def test_no_module_beside_a_package_of_the_same_name():
    """A ``x.py`` beside a package ``x/`` is shadowed by it: dead code that looks alive."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    for pkg in PACKAGES:
        for init in (root / pkg).rglob("__init__.py"):
            assert not init.parent.with_suffix(".py").exists(), init.parent.with_suffix(".py")
