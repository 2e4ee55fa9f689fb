"""Run outputs: trajectory CSV, metrics JSON, text/CSV tables, the figures and the summary's
lines.

Shared by ``simulate``, ``reproduce`` and the launcher, so that every run directory has the
same shape. The package, by job: ``data`` (trajectory CSV, weight checkpoints, metrics, JSON),
``tables`` (text tables and CSV), ``figures`` (matplotlib, imported only when a figure is
drawn), ``lines`` (the summary's lines). Import from here.
"""

from swarm_ctl.report.data import (
    TRAJECTORY_COLUMNS,
    checkpoint_weights,
    learning_metrics,
    read_trajectory_csv,
    recorded_ticks,
    run_metrics,
    trajectory_table,
    write_json,
    write_trajectory_csv,
)
from swarm_ctl.report.figures import (
    fig_cost,
    fig_disturbance,
    fig_observer_compare,
    fig_state_errors,
    fig_trajectories,
    fig_weight_distance,
    fig_weights,
    run_figures,
)
from swarm_ctl.report.lines import (
    LOCKOUT_FRACTION,
    attacks_line,
    cpu_ceiling_rtf,
    cpu_line,
    diverged,
    geofence_breaches,
    geofence_line,
    lockout_line,
    lockstep_line,
    safety_line,
    separation_line,
    summary_lines,
    uncontrolled_line,
    verdict_line,
)
from swarm_ctl.report.tables import TextTable, format_table, terminal_width, write_csv

__all__ = [
    "LOCKOUT_FRACTION",
    "TRAJECTORY_COLUMNS",
    "TextTable",
    "attacks_line",
    "checkpoint_weights",
    "cpu_ceiling_rtf",
    "cpu_line",
    "diverged",
    "fig_cost",
    "fig_disturbance",
    "fig_observer_compare",
    "fig_state_errors",
    "fig_trajectories",
    "fig_weight_distance",
    "fig_weights",
    "format_table",
    "geofence_breaches",
    "geofence_line",
    "learning_metrics",
    "lockout_line",
    "lockstep_line",
    "read_trajectory_csv",
    "recorded_ticks",
    "run_figures",
    "run_metrics",
    "safety_line",
    "separation_line",
    "summary_lines",
    "terminal_width",
    "trajectory_table",
    "uncontrolled_line",
    "verdict_line",
    "write_csv",
    "write_json",
    "write_trajectory_csv",
]
