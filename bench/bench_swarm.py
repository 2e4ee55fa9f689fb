"""The launched swarm (SITL + agent processes over MAVLink/UDP and Zenoh) on this machine.

One table (printed, and written as CSV with ``--csv``): for each mode and fleet size the
launches tried and set up, the real-time factor of the control loop (simulated s / wall s of
the slowest agent's loop, start-up excluded), ticks/s, control latency p50/p99 (vehicle sample
received -> setpoint sent, every follower tick), missed ticks (real time: agent-ticks skipped;
lock-step: must be 0), neighbour-data age p99 (simulated time between an agent's tick and the
newest neighbour state it used), and per follower tick the process CPU time and voluntary
context switches (wake-ups) of the agent processes, and the largest ‖W_a‖ any follower's actor
reached (about 1 as initialised; far more means a learner diverged: a fast swarm that does not
fly well is no result). Then the field's figure (``swarm_figure.py``; ``--txt``, ``--png``):
per row vehicles × RTF and the CPU of all processes per vehicle-tick. Default, with the
launcher's defaults: lock-step 4, 8, 16, 32, 64, 128 vehicles and real time 8, 16, 32, each
flying a few simulated seconds.

    python bench/bench_swarm.py [--duration S] [--lockstep 4,8,...] [--realtime 8,16,32]
                                [--agents-per-process auto,1] [--instance I]
                                [--csv F.csv] [--txt F.txt] [--png F.png]
    python bench/bench_swarm.py --launches 20 [--vehicles 16]   # consecutive launches
    python bench/bench_swarm.py --repeat 5 --lockstep 8 --realtime ""

``--agents-per-process`` runs every row once per K given (column K: agents per process,
their followers stepped as one batch; ``auto``, the launcher's default, is one process per
CPU this process may use but one: on two CPUs one for all; 1 is one process per agent).

``--repeat R`` runs the whole plan R times, in rounds (every row once per round, so that the
machine's load drifts over all rows alike), prints every run, then per row the median RTF
with its range, the median CPU ceiling and the median missed ticks: on a shared machine one
run of a row can differ from the next by a fifth or more.

``--launches N`` starts N consecutive short lock-step launches of ``--vehicles`` vehicles and
prints how many set up and flew (with the failing process and its last log line otherwise).

The swarm with N vehicles: the paper's settings, followers on a chain from the pinned
follower 1 plus one seeded redundant edge each (as bench_core.py), 2 m flight altitude.
Figures depend on the machine's load: print ``uptime`` beside them.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
from swarm_figure import field_columns, plot, table  # bench/, the script's own folder

from swarm_common.cpus import usable_cpus
from swarm_common.portmap import is_wide
from swarm_ctl import config
from swarm_ctl.launch import describe_failure, launch, merge, per_process
from swarm_ctl.logio import read_csv
from swarm_ctl.ports import instance_offset
from swarm_ctl.report import cpu_ceiling_rtf

COLUMNS = (
    "run", "mode", "vehicles", "per_process", "asked_per_process", "observer_command", "launches",
    "set_up", "rtf", "wall_s", "ticks_per_s", "latency_p50_ms", "latency_p99_ms",
    "missed_ticks", "missed_pct", "age_p99_ms", "cpu_us_per_tick", "wakeups_per_tick",
    "setup_s", "wa_max", "d_hat_rms_max", "final_err_max_m", "sitl_cpu_us_per_tick",
    "router_cpu_us_per_tick", "all_cpu_us_per_tick", "cpu_ceiling_rtf", "nbr_wait_p50_ms",
    "vehicle_rtf", "cpu_us_per_vehicle_tick",
)  # fmt: skip


def scenario_file(vehicles: int, directory: Path, fabric: str | None = None,
                  observer_command: str | None = None) -> Path:  # fmt: skip
    """Write a scenario with ``vehicles − 1`` followers (``fabric``: its ``swarm.zenoh_fabric``,
    ``observer_command``: its ``swarm.observer_command``; None: the defaults); returns its
    path."""
    with open(config.DEFAULT_CONFIG, "rb") as fh:
        d = tomllib.load(fh)
    n = vehicles - 1
    rng = np.random.default_rng(n)
    d["name"] = f"bench{vehicles}"
    d["followers"] = [
        {"id": i, "initial": [float(-i), float(rng.uniform(-2, 2)), float(rng.uniform(-0.5, 0.5))]}
        for i in range(1, n + 1)
    ]
    edges = [[i, i - 1, 1.0] for i in range(2, n + 1)]
    edges += [[i, int(rng.integers(1, i - 1)), 0.5] for i in range(3, n + 1)]
    d["graph"] = {"edges": edges, "pins": [[1, 1.0]]}
    d["vehicle"] = {**d.get("vehicle", {}), "altitude_m": 2.0}
    d["swarm"] = {"start_s": 6.0, "setup_timeout_s": 120.0}
    if not is_wide(vehicles):  # (the wide layout, from 32 vehicles, has room of its own)
        # api ports 14540+i would run into the GCS port 14550 beyond 10 vehicles
        d["swarm"].update(api_port_base=14600, sitl_port_base=14700)
    if fabric is not None:
        d["swarm"]["zenoh_fabric"] = fabric
    if observer_command is not None:
        d["swarm"]["observer_command"] = observer_command
    p = directory / f"bench{vehicles}.toml"
    p.write_text(config.dump_toml(d))
    return p


def _ports(instance: int | None = None, step: int = 250):
    """Port offsets for consecutive launches, sent the fleet size: with ``instance``, that
    ``--instance``'s ports for every launch; else a block per bench process and a fresh one per
    launch (4 in turn), and for a wide fleet (32 vehicles or more, a block of ~560 ports) a
    block of its own per bench process; every port below the ephemeral range (32768)."""
    i = 0
    nv = yield 0
    while True:
        if instance is not None:
            off = instance_offset(instance, nv)
        elif is_wide(nv):
            off = 10000 + (os.getpid() % 4) * 1000
        else:
            off = 14000 + (os.getpid() % 4) * 1000 + i * step
            i = (i + 1) % 4
        nv = yield off


def _offsets(instance: int | None = None):
    """``_ports`` primed: call ``.send(vehicles)`` for each launch's port offset."""
    gen = _ports(instance)
    next(gen)
    return gen


def run_one(nv: int, realtime: bool, duration: float, tmpd: Path, offset: int,
            fabric: str | None = None, agents_per_process: int | str = 1,
            observer_command: str | None = None) -> dict:  # fmt: skip
    """One launch; returns its row (``set_up`` 0 with ``error`` if it failed)."""
    sc_path = scenario_file(nv, tmpd, fabric, observer_command)
    sc = config.load(sc_path)
    k = per_process(agents_per_process, sc)
    oc = sc.swarm.observer_command
    if oc == "auto":
        oc = "reported" if realtime else "sent"
    out = tmpd / f"{'rt' if realtime else 'ls'}{nv}k{k}{oc}"
    row: dict = {"mode": "realtime" if realtime else "lockstep", "vehicles": nv,
                 "per_process": k, "asked_per_process": str(agents_per_process),
                 "observer_command": oc, "launches": 1}  # fmt: skip
    try:
        m = launch(sc_path, out, duration_s=duration, realtime=realtime, port_offset=offset,
                   figures=False, quiet=True, agents_per_process=k)  # fmt: skip
    except Exception as exc:  # a launch that broke is a failed row, not the end of the bench
        row["set_up"] = 0
        row["error"] = f"launch raised {type(exc).__name__}: {exc}"
        return row
    if m["failed"]:
        row["set_up"] = 0
        row["error"] = describe_failure(m, out)
        return row
    agents = m["agents"]
    followers = [a for k, a in agents.items() if k != "0"]
    lat, age, wa = [], [], []
    for i in range(1, nv):
        cols, rows = read_csv(out / f"agent{i}.csv")
        lat.append(rows[:, cols.index("latency_s")])
        age.append(rows[:, cols.index("max_nbr_age_s")])
        wa.append(np.nanmax(rows[:, cols.index("wa_norm")], initial=0.0))
    lat, age = np.concatenate(lat), np.concatenate(age)
    waits = [a.get("nbr_wait_p50_s", math.nan) for a in followers]
    steps = sum(a["steps"] for a in followers)
    missed = sum(a["missed_ticks"] for a in followers)
    cpu = [a["loop_cpu_s"] / max(1, a["steps"]) for a in followers]
    wake = [a["loop_wakeups"] / max(1, a["steps"]) for a in followers]
    row.update(
        set_up=1,
        rtf=m.get("real_time_factor", math.nan),
        wall_s=m["loop_wall_s"],
        ticks_per_s=m["steps"] / m["loop_wall_s"],
        latency_p50_ms=np.percentile(lat, 50) * 1e3,
        latency_p99_ms=np.percentile(lat, 99) * 1e3,
        missed_ticks=missed,
        missed_pct=100.0 * missed / max(1, missed + steps),
        age_p99_ms=np.percentile(age, 99) * 1e3,
        cpu_us_per_tick=float(np.median(cpu)) * 1e6,
        wakeups_per_tick=float(np.median(wake)),
        setup_s=float(np.median([a["setup_s"] for a in agents.values()])),
        # lock-step: how long a tick waited for the neighbours' states, the follower that
        # waited most (its median; part of its latency): a process's agents step together
        nbr_wait_p50_ms=math.nan if realtime else 1e3 * float(np.nanmax(waits)),
        wa_max=float(max(wa)),  # the learner's health: ~1 as initialised, far more if it diverged
    )
    row.update(_flight(out))
    row.update(_budget(m.get("cpu_per_tick"), sc.dt_s))
    row.update(field_columns(row))
    return row


def _budget(budget: dict | None, dt_s: float) -> dict:
    """The launch's CPU per tick (``launch`` metrics ``cpu_per_tick``): the SITL's, the
    router's and all processes' µs per tick, and the RTF no run can beat on this machine's
    CPUs (``report.cpu_ceiling_rtf``: every CPU busy all the time)."""
    if not budget:
        return {}
    per = budget["processes"]
    total = budget["total_us"]
    return {
        "sitl_cpu_us_per_tick": per.get("sitl", math.nan),
        "router_cpu_us_per_tick": per.get("router", math.nan),
        "all_cpu_us_per_tick": total,
        "cpu_ceiling_rtf": cpu_ceiling_rtf(total, dt_s),
    }


def _flight(out: Path) -> dict:
    """How well the run flew: the worst follower's RMS error of its wind estimate d̂ (both
    channels, against the wind the SITL applied to its vehicle; from 2 s on, missed ticks
    left out) and the worst follower's final distance from its formation slot (m)."""
    sc = config.load(out / "scenario.toml")
    res = merge(sc, out)
    k0 = min(round(2.0 / sc.dt_s), res.d_hat.shape[0] - 1)
    err = res.d_hat[k0:, 0] - res.d[k0:, 0, 1:]
    rms = [math.sqrt(float(np.nanmean(err[:, i] ** 2))) for i in range(sc.n)]
    rel = res.pose[-1, 0, 1:, :2] - res.pose[-1, 0, :1, :2]
    slot = np.linalg.norm(rel - sc.formation.offset_array(sc.n)[1:], axis=1)
    return {"d_hat_rms_max": max(rms), "final_err_max_m": float(np.nanmax(slot))}


def _fmt(row: dict) -> str:
    head = (f"{row['mode']:>8} {row['vehicles']:>3} {row['per_process']:>2} "
            f"{row['observer_command']:>8} {row['set_up']:>2}/{row['launches']:<2}")  # fmt: skip
    if not row["set_up"]:
        return head + "  failed"
    return (
        f"{head} {row['rtf']:>6.2f}x {row['wall_s']:>6.1f} {row['ticks_per_s']:>7.0f} "
        f"{row['latency_p50_ms']:>7.2f} {row.get('nbr_wait_p50_ms', math.nan):>6.2f} "
        f"{row['latency_p99_ms']:>7.2f} "
        f"{row['missed_ticks']:>6d} {row['missed_pct']:>6.2f} {row['age_p99_ms']:>7.1f} "
        f"{row['cpu_us_per_tick']:>7.0f} {row['wakeups_per_tick']:>6.1f} {row['setup_s']:>6.1f} "
        f"{row['wa_max']:>6.2f} {row['d_hat_rms_max']:>6.2f} {row['final_err_max_m']:>6.2f} "
        f"{row.get('sitl_cpu_us_per_tick', math.nan):>6.0f} "
        f"{row.get('all_cpu_us_per_tick', math.nan):>6.0f} "
        f"{row.get('cpu_ceiling_rtf', math.nan):>6.2f}x"
    )


HEADER = (
    f"{'mode':>8} {'N':>3} {'K':>2} {'observer':>8} {'ok':>5} {'RTF':>7} {'wall s':>6} "
    f"{'ticks/s':>7} {'lat p50':>7} {'wait':>6} {'lat p99':>7} {'missed':>6} {'miss %':>6} "
    f"{'age p99':>7} "
    f"{'cpu us':>7} {'wakes':>6} {'setup':>6} {'|W_a|':>6} {'d RMS':>6} {'slot':>6} "
    f"{'SITL':>6} {'all':>6} {'ceil':>7}\n"
    f"{'':>8} {'':>3} {'':>2} {'command':>8} {'':>5} {'':>7} {'':>6} {'':>7} {'ms':>7} "
    f"{'p50 ms':>6} {'ms':>7} {'ticks':>6} {'':>6} {'ms':>7} {'/tick':>7} {'/tick':>6} "
    f"{'s':>6} {'max':>6} "
    f"{'m/s':>6} {'err m':>6} {'us/tk':>6} {'us/tk':>6} {'RTF':>7}"
)


SUMMARY_HEADER = (
    f"{'mode':>8} {'N':>3} {'K':>2} {'observer':>8} {'ok':>5} {'RTF':>7} {'min':>7} {'max':>7} "
    f"{'ceil':>7} {'miss %':>6} {'all cpu':>7}"
)


def summarize(rows: list[dict]) -> list[dict]:
    """Per (mode, N, K asked, observer command): the median of its runs that set up (RTF,
    missed ticks, CPU, ceiling...) with the RTF's range, the runs tried and set up."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = (r["mode"], r["vehicles"], r["asked_per_process"], r["observer_command"])
        groups.setdefault(key, []).append(r)
    out = []
    for runs in groups.values():
        ok = [r for r in runs if r["set_up"]]
        m = {k: runs[0][k] for k in ("mode", "vehicles", "per_process", "asked_per_process",
                                      "observer_command")}  # fmt: skip
        m.update(launches=len(runs), set_up=len(ok))
        for k in (c for c in COLUMNS if c not in m and c != "run"):
            vals = [r[k] for r in ok if isinstance(r.get(k), (int, float))]
            if vals:
                m[k] = float(np.median(vals))
        if ok:
            m["rtf_min"] = min(r["rtf"] for r in ok)
            m["rtf_max"] = max(r["rtf"] for r in ok)
        out.append(m)
    return out


def _fmt_summary(m: dict) -> str:
    head = (f"{m['mode']:>8} {m['vehicles']:>3} {m['per_process']:>2} "
            f"{m['observer_command']:>8} {m['set_up']:>2}/{m['launches']:<2}")  # fmt: skip
    if not m["set_up"]:
        return head + "  failed"
    return (f"{head} {m['rtf']:>6.2f}x {m['rtf_min']:>6.2f}x {m['rtf_max']:>6.2f}x "
            f"{m.get('cpu_ceiling_rtf', math.nan):>6.2f}x {m['missed_pct']:>6.2f} "
            f"{m.get('all_cpu_us_per_tick', math.nan):>7.0f}")  # fmt: skip


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def _per_process(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def launches(n: int, nv: int, duration: float, agents_per_process: int | str = "auto",
             instance: int | None = None) -> int:  # fmt: skip
    """``n`` consecutive lock-step launches of ``nv`` vehicles; prints each and the count."""
    ok = 0
    ports = _offsets(instance)
    for i in range(n):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.monotonic()
            row = run_one(nv, False, duration, Path(tmp), ports.send(nv),
                          agents_per_process=agents_per_process)  # fmt: skip
            wall = time.monotonic() - t0
        ok += row["set_up"]
        what = "ok" if row["set_up"] else "FAILED\n" + row["error"]
        print(f"launch {i + 1:>2}/{n}: {nv} vehicles, {wall:5.1f} s: {what}", flush=True)
    print(f"{ok} of {n} launches of {nv} vehicles set up and flew")
    return ok


LOCKSTEP = (4, 8, 16, 32, 64, 128)  # default fleet sizes, lock-step ...
REALTIME = (8, 16, 32)  # ... and real time (200 Hz: 64 and more exceed two CPUs' budget)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--lockstep", type=_ints, default=list(LOCKSTEP), help="fleet sizes")
    ap.add_argument("--realtime", type=_ints, default=list(REALTIME), help="fleet sizes")
    ap.add_argument("--csv", type=Path, help="also write the table here")
    ap.add_argument("--txt", type=Path, help="also write the field's table (N x RTF) here")
    ap.add_argument("--png", type=Path, help="also plot RTF, N x RTF, CPU per vehicle-tick and "
                    "missed ticks against N here")  # fmt: skip
    ap.add_argument("--instance", type=int, default=None, metavar="I",
                    help="every launch on the ports of --instance I (default: offsets of "
                    "the bench's own)")  # fmt: skip
    ap.add_argument("--launches", type=int, default=0, help="N consecutive launches instead")
    ap.add_argument("--vehicles", type=int, default=16, help="fleet size for --launches")
    ap.add_argument("--agents-per-process", type=_per_process, default=["auto"], metavar="K,...",
                    help="agents per process, every row once per K; auto (the launcher's "
                    "default): one process per CPU it may use but one; 1: one per agent")  # fmt: skip
    ap.add_argument("--observer-command", type=_per_process, default=[None], metavar="C,...",
                    help="swarm.observer_command of every row, once per value given (sent, "
                         "reported, auto; default: the scenario default, auto)")  # fmt: skip
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        metavar="R",
        help="run the whole plan R times, in rounds, and print medians",
    )
    ap.add_argument("--fabric", choices=("mesh", "router"), default=None,
                    help="swarm.zenoh_fabric of every run (default: the scenario default)")  # fmt: skip
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error(f"--repeat {args.repeat}: must be an integer >= 1")
    if args.launches:
        ok = launches(args.launches, args.vehicles, min(args.duration, 1.0),
                      args.agents_per_process[0], args.instance)  # fmt: skip
        return 0 if ok == args.launches else 1
    fabric = args.fabric or "scenario default"
    load0 = os.getloadavg()
    print(f"{args.duration:g} s simulated per run, T = 5 ms, Zenoh fabric: {fabric}; "
          f"load {load0[0]:.2f}")  # fmt: skip
    print(HEADER, flush=True)
    rows = []
    ports = _offsets(args.instance)
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        plan = [(nv, False) for nv in args.lockstep] + [(nv, True) for nv in args.realtime]
        for r in range(1, args.repeat + 1):
            for (nv, realtime), k, oc in ((p, k, oc) for p in plan
                                          for k in args.agents_per_process
                                          for oc in args.observer_command):  # fmt: skip
                row = run_one(nv, realtime, args.duration, tmpd, ports.send(nv), args.fabric,
                              k, oc)  # fmt: skip
                row["run"] = r
                rows.append(row)
                print(_fmt(row), flush=True)
                if not row["set_up"]:
                    print(row["error"], file=sys.stderr)
    load1 = os.getloadavg()
    print(f"load {load1[0]:.2f} at the end")
    if args.repeat > 1:
        print(f"\nmedians of {args.repeat} runs\n" + SUMMARY_HEADER)
        for m in summarize(rows):
            print(_fmt_summary(m))
    shown = rows if args.repeat == 1 else summarize(rows)
    loads = (f"load average (1 / 5 / 15 min) {' / '.join(f'{x:.2f}' for x in load0)} at the "
             f"start, {' / '.join(f'{x:.2f}' for x in load1)} at the end, {usable_cpus()} CPUs")  # fmt: skip
    heading = (f"the field's figure: {args.duration:g} s per run"
               f"{f', medians of {args.repeat}' if args.repeat > 1 else ''}; {loads}")  # fmt: skip
    text = table(shown, heading)
    print("\n" + text, end="")
    if args.txt is not None:
        args.txt.write_text(text)
        print(f"wrote {args.txt}")
    if args.csv is not None:
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, COLUMNS, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        print(f"wrote {args.csv}")
    if args.png is not None:
        plot(shown, args.png, f"swarm-ctl launch, plain defaults, on this machine "
             f"({usable_cpus()} CPUs; load {load0[0]:.1f} -> {load1[0]:.1f})")  # fmt: skip
        print(f"wrote {args.png}")
    return 0 if all(r["set_up"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
