"""The field's figure of a swarm bench run: vehicles × real-time factor and CPU per vehicle-tick.

``bench_swarm.py`` measures; this module turns its rows into the table and the plot that
compare with other swarm simulators. A vehicle-tick is one vehicle flown one control period
T (5 ms): the CPU per vehicle-tick is the CPU time of every process of the launch (SITL,
router, agents) per tick, divided by the vehicles N. Flat in N means the swarm costs N times
one vehicle; growing with N names work that grows faster than the fleet.

The peers (issue 24), vehicles × RTF per process: a Python SITL that speaks its protocol
(Crazyswarm2's simulator with a proposed speed-up, 16 drones at 0.60×: 9.6), and
gym-pybullet-drones without any protocol (10 drones at 2.1–2.3×: 21–23).
"""

from __future__ import annotations

import math
from pathlib import Path

# (label, vehicles, RTF low, RTF high) of the peers, as the issue quotes them
PEERS = (
    ("Crazyswarm2 sim (proposed speed-up)", 16, 0.60, 0.60),
    ("gym-pybullet-drones (no protocol)", 10, 2.1, 2.3),
)


def field_columns(row: dict) -> dict:
    """The row's vehicles × RTF (lock-step rows only) and CPU µs per vehicle-tick (all
    processes), NaN if unknown."""
    n = row["vehicles"]
    # the figure is a lock-step one: a real-time run flies at 1x by construction
    lockstep = row.get("set_up") and row["mode"] == "lockstep"
    rtf = row.get("rtf", math.nan) if lockstep else math.nan
    cpu = row.get("all_cpu_us_per_tick", math.nan)
    return {"vehicle_rtf": n * rtf, "cpu_us_per_vehicle_tick": cpu / n}


TABLE_HEADER = (
    f"{'mode':>9} {'N':>4} {'K':>4} {'RTF':>7} {'N x RTF':>8} {'CPU us':>8} {'SITL us':>8} "
    f"{'agents us':>9} {'missed %':>8} {'ceiling':>8}\n"
    f"{'':>9} {'':>4} {'':>4} {'':>7} {'':>8} {'/veh-tick':>8} {'/veh-tick':>8} "
    f"{'/veh-tick':>9} {'':>8} {'RTF':>8}"
)


def table_line(row: dict) -> str:
    """One line of the field's table: mode, N, agents per process, RTF, N × RTF, CPU µs per
    vehicle-tick (all processes, the SITL's, the agents'), missed ticks %, the CPU ceiling."""
    head = f"{row['mode']:>9} {row['vehicles']:>4} {row['per_process']:>4}"
    if not row.get("set_up"):
        return head + "  failed"
    n = row["vehicles"]
    f = field_columns(row)
    sitl = row.get("sitl_cpu_us_per_tick", math.nan)
    agents = (
        row.get("all_cpu_us_per_tick", math.nan) - sitl - row.get("router_cpu_us_per_tick", 0.0)
    )
    return (
        f"{head} {row['rtf']:>6.2f}x {f['vehicle_rtf']:>8.1f} "
        f"{f['cpu_us_per_vehicle_tick']:>8.0f} {sitl / n:>8.0f} {agents / n:>9.0f} "
        f"{row['missed_pct']:>8.2f} {row.get('cpu_ceiling_rtf', math.nan):>7.2f}x"
    )


def table(rows: list[dict], heading: str) -> str:
    """The field's table of ``rows`` (lock-step first, then real time, by N) as text."""
    order = sorted(rows, key=lambda r: (r["mode"] != "lockstep", r["vehicles"]))
    return "\n".join([heading, TABLE_HEADER, *(table_line(r) for r in order)]) + "\n"


def plot(rows: list[dict], path: Path, title: str) -> None:
    """Four panels against N (log scale): lock-step RTF with its CPU ceiling, vehicles × RTF
    with the peers' figures, CPU per vehicle-tick (all processes, the SITL's, the agents'),
    and real-time missed ticks; a line per process shape K asked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    (ax_rtf, ax_nrtf), (ax_cpu, ax_miss) = axes
    ok = [r for r in rows if r.get("set_up")]
    shapes = sorted({r["asked_per_process"] for r in ok})

    def series(mode: str, k: str, fn) -> tuple[list, list]:
        pts = sorted((r["vehicles"], fn(r)) for r in ok
                     if r["mode"] == mode and r["asked_per_process"] == k)  # fmt: skip
        return [p[0] for p in pts], [p[1] for p in pts]

    for k in shapes:
        label = {"1": "one process per agent", "auto": "defaults (auto)"}.get(k, f"K = {k}")
        n, y = series("lockstep", k, lambda r: r["rtf"])
        if n:
            (line,) = ax_rtf.plot(n, y, "o-", label=f"{label}: lock-step")
            n2, c2 = series("lockstep", k, lambda r: r.get("cpu_ceiling_rtf", math.nan))
            ax_rtf.plot(
                n2, c2, "--", color=line.get_color(), alpha=0.6, label=f"{label}: CPU ceiling"
            )
            n3, y3 = series("lockstep", k, lambda r: field_columns(r)["vehicle_rtf"])
            ax_nrtf.plot(n3, y3, "o-", color=line.get_color(), label=f"swarm-ctl, {label}")
        for mode, style in (("lockstep", "o-"), ("realtime", "s:")):
            n, y = series(mode, k, lambda r: field_columns(r)["cpu_us_per_vehicle_tick"])
            if n:
                (line,) = ax_cpu.plot(n, y, style, label=f"{label}, {mode}: all processes")
                if mode == "lockstep":
                    ns, ys = series(mode, k, lambda r: r.get("sitl_cpu_us_per_tick", math.nan)
                                    / r["vehicles"])  # fmt: skip
                    ax_cpu.plot(ns, ys, "^--", color=line.get_color(), alpha=0.6,
                                label=f"{label}, {mode}: SITL")  # fmt: skip
        n, y = series("realtime", k, lambda r: r["missed_pct"])
        if n:
            ax_miss.plot(n, y, "s-", label=label)
    for (name, nv, lo, hi), colour in zip(PEERS, ("tab:red", "tab:purple"), strict=True):
        ax_nrtf.errorbar([nv], [nv * (lo + hi) / 2], yerr=[[nv * (hi - lo) / 2]], fmt="D",
                         color=colour, capsize=4, label=f"{name}, one process")  # fmt: skip
    ax_rtf.axhline(1.0, color="grey", lw=0.8)
    ax_rtf.set_ylabel("real-time factor, lock-step")
    ax_rtf.set_yscale("log")
    ax_rtf.set_yticks(
        [0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10], ["0.05", "0.1", "0.2", "0.5", "1", "2", "5", "10"]
    )
    ax_nrtf.set_ylabel("vehicles x real-time factor, lock-step")
    ax_cpu.set_ylabel("CPU us per vehicle-tick (T = 5 ms)")
    ax_cpu.set_ylim(bottom=0)
    ax_miss.set_ylabel("missed agent-ticks, % (real time, 200 Hz)")
    ax_miss.set_ylim(bottom=0)
    ax_nrtf.set_ylim(bottom=0)
    sizes = sorted({r["vehicles"] for r in ok})
    for ax in axes.ravel():
        ax.set_xscale("log", base=2)
        if sizes:
            ax.set_xticks(sizes, [str(s) for s in sizes])
            ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xlabel("vehicles N")
        ax.grid(alpha=0.3, which="both")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


__all__ = ["PEERS", "field_columns", "plot", "table", "table_line"]
