"""Before a launch starts anything: the scenario document it runs (resized, overridden,
its ports moved to the instance), the agents per process, the checks that need the whole
launch, and a run folder cleared of an earlier run."""

from __future__ import annotations

import tomllib
from pathlib import Path

from swarm_common import portmap
from swarm_common.cpus import usable_cpus
from swarm_ctl import config, extras, fleet, ports
from swarm_ctl.config import ConfigError, HostShare, Scenario
from swarm_ctl.launch.sitl_setup import min_start_s
from swarm_ctl.ports import shifted

STALE = (
    "agent*.csv",
    "agent*.json",
    "agent*.weights.npz",
    "agent*.part*",
    "agent*.ready",
    "logs/*.log",
    "sitl/*",
    "*.png",
    "trajectory.csv",
    "metrics.json",
    "processes.json",
    "scenario.toml",
    "sitl.toml",
    "sitl.restart.toml",
    "pki/*",
    "router.json5",
)


def clear_previous_run(out: Path) -> None:
    """Remove what an earlier run left in ``out``: a folder holds only its run (a weight
    checkpoint would be restored by --rejoin, an old plant log or agent log merged)."""
    for pattern in STALE:
        for path in out.glob(pattern):
            if path.is_file() or path.is_symlink():
                path.unlink(missing_ok=True)


def scenario_data(
    cfg: str | Path | None,
    *,
    duration_s: float | None = None,
    personality: str | None = None,
    overrides: dict | None = None,
    port_offset: int = 0,
    instance: int = 0,
    count: int | None = None,
    topology: str = "random",
    seed: int = 0,
    formation: str = "wedge",
) -> tuple[Path, dict]:
    """The scenario document a launch (or ``simulate``) runs: the file, resized by ``--count``,
    with the command line's overrides and the instance's ports."""
    src = config.resolve(cfg)
    try:
        data = tomllib.loads(src.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{src}: not valid TOML: {exc}") from None
    if count is not None:
        data = fleet.generate(data, count, topology, seed, formation)
    over = dict(overrides or {})
    if duration_s is not None:
        over = config.merge(over, {"timing": {"duration_s": duration_s}})
    if personality is not None:
        over = config.merge(over, {"vehicle": {"personality": personality}})
    data = config.merge(data, over)
    if portmap.is_wide(ports.data_vehicles(data)):  # a large swarm from a file, not --count
        data = {
            **data,
            "swarm": fleet.fleet_ports(dict(data.get("swarm", {})), ports.data_vehicles(data)),
        }
    moved = port_offset + ports.instance_offset(instance, ports.data_vehicles(data))
    return src, shifted(data, moved)


def process_shape(agents: int, cpus: int) -> int:
    """Agents per process the launcher chooses for ``agents`` agents on ``cpus`` usable CPUs
    (the default, ``--agents-per-process auto``): the agents spread evenly over one process
    per CPU but one (the SITL's and the router's), so on one or two CPUs every agent in one
    process, where that measured fastest from 4 vehicles up (docs/scale.md, "The default
    shape"); on four CPUs 16 agents fly as 3 processes of 6, 6 and 4."""
    if agents < 1 or cpus < 1:
        raise ValueError(f"process_shape({agents}, {cpus}): agents and cpus must be >= 1")
    return max(1, -(-agents // max(1, cpus - 1)))


def per_process(value: int | str, sc: Scenario, share=None) -> int:
    """Agents per process from ``--agents-per-process``: K >= 1, or "auto" (the default):
    ``process_shape`` of this host's agents and the CPUs this process may use
    (``swarm_common.cpus.usable_cpus``: affinity and cgroup quota, not the host's count)."""
    if str(value).strip() == "auto":
        agents = sc.n + 1 if share is None else len(share.agents)
        return process_shape(agents, usable_cpus())
    try:
        k = int(value)
    except ValueError:
        k = 0
    if k < 1:
        raise ConfigError(f"--agents-per-process = {value}: must be an integer >= 1 or auto")
    return k


def check_view(sc: Scenario, port: int) -> None:
    """ConfigError if the view cannot serve this swarm on ``port``."""
    if not 0 <= port < 65536:
        raise ConfigError(f"--view-port = {port}: must be 0 (OS-chosen) .. 65535")
    if sc.swarm.zenoh_tls and sc.swarm.zenoh_tls_dir:  # else the launcher makes a PKI with it
        from swarm_ctl.fabric import viewer_tls

        viewer_tls(sc)  # the view's certificate: a ConfigError naming the missing file


def check_launchable(
    sc: Scenario, share: HostShare | None, view_port: int | None, figures: bool = False
) -> None:
    """ConfigError (nothing started) for what the scenario alone cannot say: a split TLS swarm
    without one CA, a view that cannot serve it, a start before every vehicle can hover, an
    extra (view, figures) the run would need but is not installed."""
    src = sc.source
    if share is not None and sc.swarm.zenoh_tls and not sc.swarm.zenoh_tls_dir:
        raise ConfigError(
            f"{src}: swarm.zenoh_tls = true with [[hosts]]: every host needs the same CA: set "
            "swarm.zenoh_tls_dir (python -m transports.zenoh_security DIR --swarm-id ID "
            "--agents N --router-host ADDR makes one; copy it to every host)"
        )
    if view_port is not None:
        check_view(sc, view_port)
        extras.check("view")
    if figures and share is None:  # a host's share merges nothing (merge-hosts draws them)
        extras.check("figures")
    need = min_start_s(sc)
    if sc.swarm.start_s < need:
        raise ConfigError(
            f"{src}: swarm.start_s = {sc.swarm.start_s}: must be >= {need:.1f} s for a "
            f"{sc.vehicle.personality} climb to vehicle.altitude_m = {sc.altitudes().max():g} m "
            "(every vehicle must hover before the common start)"
        )
