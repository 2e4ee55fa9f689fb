"""``swarm-ctl launch``: the SITL and one process per agent on loopback, one run folder.

The launcher takes a run folder of its own (``runs/<scenario>/<UTC time>/`` with a ``latest``
link, or ``--out``; locked, see swarm_ctl.runs), checks that every port it needs is free
(swarm_ctl.ports), writes the resolved scenario (``scenario.toml``) and the SITL's
configuration (``sitl.toml``), starts ``python -m sitl_sim`` and ``swarm-ctl agent`` for
agents 0..n, shows progress (simulated time, real-time factor, worst consensus error), and at
the end merges the SITL's plant log and the agents' logs into ``trajectory.csv`` (the
reference simulation's format), ``metrics.json`` and the figures.

Ctrl-C or SIGTERM (docs/launch.md): the children run in process groups of their own, so a
terminal's Ctrl-C reaches the launcher only. The first signal asks the agents to stop (each
holds and lands its vehicle) while the SITL keeps flying; once every vehicle is disarmed on
the ground the SITL stops and what was flown is merged (``interrupted_at_s`` in the
metrics). A second signal stops everything at once. Every child also dies with the launcher
(the kernel's parent-death signal), so no process is left behind: within about 5 s, 30 s at
most (docs/shutdown.md).

The package, by job: ``run`` (``launch()``: checks, run folder, flight, results), ``prepare``
(the scenario document, agents per process, checks needing the whole launch), ``sitl_setup``
(the SITL's table and set-up timing), ``supervisor`` (``Launcher``: start order, stop,
land), ``watch`` (the watch loop and its progress line), ``children`` (process groups, log
tails), ``cpu`` (the CPU budget), ``merge`` (per-process logs -> one run), ``outcome``
(counters and failure text). Import from here.
"""

from swarm_ctl.config import ConfigError
from swarm_ctl.launch.children import Child, plant_armed, tail_row
from swarm_ctl.launch.cpu import CpuBudget
from swarm_ctl.launch.merge import merge, merge_hosts
from swarm_ctl.launch.outcome import (
    attack_counters,
    describe_failure,
    lockstep_counters,
    sitl_stats,
)
from swarm_ctl.launch.prepare import (
    STALE,
    check_view,
    clear_previous_run,
    per_process,
    process_shape,
    scenario_data,
)
from swarm_ctl.launch.run import launch
from swarm_ctl.launch.sitl_setup import min_start_s, setup_pace, sitl_config
from swarm_ctl.launch.supervisor import Launcher
from swarm_ctl.ports import shifted

__all__ = [
    "STALE",
    "Child",
    "ConfigError",
    "CpuBudget",
    "Launcher",
    "attack_counters",
    "check_view",
    "clear_previous_run",
    "describe_failure",
    "launch",
    "lockstep_counters",
    "merge",
    "merge_hosts",
    "min_start_s",
    "per_process",
    "plant_armed",
    "process_shape",
    "scenario_data",
    "setup_pace",
    "shifted",
    "sitl_config",
    "sitl_stats",
    "tail_row",
]
