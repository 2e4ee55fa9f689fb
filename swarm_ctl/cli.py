"""The ``swarm-ctl`` command line: thin argparse shells over typed functions.

User mistakes (bad config, missing file) print one line and exit with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from swarm_ctl.config import ConfigError

if TYPE_CHECKING:
    from swarm_ctl.sim import SimResult


def simulate_main(
    cfg: str | None,
    out: Path | None,
    wire_float32: bool | None = None,
    duration_s: float | None = None,
    figures: bool = True,
    progress: bool = True,
    count: int | None = None,
    topology: str = "random",
    seed: int = 0,
    formation: str = "wedge",
    safety_m: float | None = None,
) -> dict:
    """Run the reference simulation and write trajectory.csv, metrics.json and figures.

    ``out`` None: a new ``runs/simulate/<scenario>/<UTC time>/`` folder. ``safety_m``: the
    separation layer's r over the scenario's ``[safety] min_separation_m`` (0: off). Returns the
    metrics (``out`` the folder); the last line printed is the consensus verdict."""
    from swarm_ctl import config, extras, report, runs, sim
    from swarm_ctl.launch import scenario_data

    if figures:
        extras.check("figures")
    over = None if safety_m is None else {"safety": {"min_separation_m": safety_m}}
    src, data = scenario_data(cfg, duration_s=duration_s, count=count, topology=topology,
                              seed=seed, formation=formation, overrides=over)  # fmt: skip
    sc = config.parse(data, str(src))
    out, lock = runs.open_run_dir(out, sc.name, root=runs.RUNS_ROOT / "simulate")
    try:
        (out / "scenario.toml").write_text(f"# resolved from {src}\n" + config.dump_toml(data))
        res = sim.simulate(sc, wire_float32=wire_float32, progress=progress)
        steps = res.t_s.size
        print(
            f"{sc.name}: {steps} steps x {sc.n} followers, simulation loop {res.loop_s:.3f} s "
            f"({steps * (sc.n + 1) / res.loop_s:,.0f} agent-steps/s)"
        )
        t0 = time.perf_counter()
        wire = sc.wire_float32 if wire_float32 is None else wire_float32
        m = write_simulation(res, out, wire, figures)
    finally:
        lock.release()
    print_summary(m)
    dt = time.perf_counter() - t0
    wrote = "trajectory.csv, metrics.json" + (", figures" if m["figures"] else ", no figures")
    print(f"  wrote {out}/ ({wrote}) in {dt:.1f} s")
    print(report.verdict_line(m))
    return m


def write_simulation(res: SimResult, out: Path, wire_float32: bool, figures: bool) -> dict:
    """trajectory.csv, metrics.json and (``figures``) the PNGs of a simulated run in ``out``;
    returns the metrics."""
    from swarm_ctl import report

    report.write_trajectory_csv(report.trajectory_table(res), out / "trajectory.csv")
    m = report.run_metrics(res)
    m["wire_float32"] = wire_float32
    m["figures"] = [p.name for p in report.run_figures(res, out)] if figures else []
    m["out"] = str(out)
    report.write_json(m, out / "metrics.json")
    return m


def print_summary(m: dict) -> None:
    """The metric lines of a finished run (simulated or launched), before the verdict."""
    from swarm_ctl.report import summary_lines

    for line in summary_lines(m):
        print(line)


def agent_main(
    cfg: str,
    agent_ids: int | str,
    vehicle_url: str | None,
    run_dir: Path | None,
    realtime: bool,
    rejoin: bool = False,
) -> int:
    """One agent process (or one process flying several agents, ``--id 1-4``):
    ``swarm_ctl.agent.process.run_agents``."""
    from swarm_ctl.agent.process import run_agents

    return run_agents(cfg, agent_ids, vehicle_url, run_dir, realtime, rejoin)


EXIT_FAILED, EXIT_DIVERGED, EXIT_ATTACKED, EXIT_INTERRUPTED = 1, 3, 4, 130


def launch_main(args: argparse.Namespace) -> int:
    """The launcher command. Exit status: 0 a run that finished (consensus reached or not),
    1 a process failed, 3 the run diverged, 4 neighbours were locked out, 130 interrupted."""
    from swarm_ctl.launch import launch

    over = None if args.safety is None else {"safety": {"min_separation_m": args.safety}}
    m = launch(args.config, args.out, realtime=args.realtime, duration_s=args.duration,
               port_offset=args.port_offset, instance=args.instance, overrides=over,
               personality=args.personality, figures=not args.no_figures,
               restart_sitl=args.restart_sitl, count=args.count, topology=args.topology,
               seed=args.seed, formation=args.formation,
               view_port=args.view_port if args.view else None, host=args.host,
               agents_per_process=args.agents_per_process)  # fmt: skip
    return launch_outcome(m)


def launch_outcome(m: dict) -> int:
    """Print what a launch returned (``launch()``'s metrics) and give its exit status."""
    from swarm_ctl import report
    from swarm_ctl.launch import describe_failure

    out = Path(m["out"])
    if m.get("aborted"):
        print(f"swarm-ctl launch: stopped at once (second interrupt) at t = "
              f"{m['interrupted_at_s']:.2f} s; partial logs in {out}/", file=sys.stderr)  # fmt: skip
        return EXIT_INTERRUPTED
    interrupted = "interrupted_at_s" in m
    failed = [f for f in m["failed"] if f != "interrupted"]
    if failed:
        print(f"swarm-ctl launch: failed: {', '.join(failed)}", file=sys.stderr)
        print(describe_failure({**m, "failed": failed}, out), file=sys.stderr)
    if "host" in m and "consensus" not in m and not failed and not interrupted:
        print(f"host {m['host']}: its agents flew {sorted(m['agents'])}; logs in {out}/ "
              "(put every host's folder together: swarm-ctl merge-hosts OUT DIR...)")  # fmt: skip
        return 0
    if "consensus" not in m:
        if interrupted:
            print(f"interrupted at t = {m['interrupted_at_s']:.2f} s, before the run had "
                  f"data to merge; logs in {out}/")  # fmt: skip
            return EXIT_INTERRUPTED
        return EXIT_FAILED
    locked = print_launch_summary(m, out, interrupted)
    if interrupted:
        return EXIT_INTERRUPTED
    if failed:
        return EXIT_FAILED
    if report.diverged(m):
        return EXIT_DIVERGED
    if locked:
        return EXIT_ATTACKED
    return 0


def print_launch_summary(m: dict, out: Path, interrupted: bool) -> str:
    """The summary of a launched run that merged, down to the verdict; returns the lock-out
    line ('' if no follower was locked out)."""
    from swarm_ctl import report

    rtf = f" (control loop RTF {m['real_time_factor']:.2f}x)" if m.get("real_time_factor") else ""
    print(f"{m['scenario']}: {m['steps']} steps in {m['wall_s']:.1f} s wall{rtf}")
    if interrupted:
        landed = "all vehicles landed and disarmed" if m.get("landed") else "NOT all seen landed"
        print(f"  interrupted at t = {m['interrupted_at_s']:.2f} s ({landed}); the metrics "
              "cover what was flown")  # fmt: skip
    print_summary(m)
    print("  " + report.attacks_line(m))
    locked = report.lockout_line(m)
    for line in (report.lockstep_line(m), report.cpu_line(m), locked,
                 report.uncontrolled_line(m), report.geofence_line(m)):  # fmt: skip
        if line:
            print("  " + line)
    wrote = "trajectory.csv, metrics.json" + (", figures" if m["figures"] else ", no figures")
    print(f"  wrote {out}/ ({wrote}, logs/, sitl/)")
    print(report.verdict_line(m))
    return locked


def _swarm_args(p: argparse.ArgumentParser) -> None:
    """--count/--topology/--seed/--formation, shared by simulate and launch."""
    from swarm_ctl import fleet

    p.add_argument("--count", type=int, metavar="N",
                   help=f"a swarm of N followers (1..{fleet.MAX_COUNT}) made from the scenario")  # fmt: skip
    p.add_argument("--topology", choices=fleet.TOPOLOGIES, default="random",
                   help="graph of a --count swarm (always a spanning tree from the leader)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of a --count swarm's graph and spawn")
    p.add_argument("--formation", choices=fleet.FORMATIONS, default="wedge",
                   help="formation preset of a --count swarm (offsets and altitude layers)")  # fmt: skip


def view_main(args: argparse.Namespace) -> int:
    """The view command: replay RUN_DIR, or attach to a running swarm (blocks until Ctrl-C)."""
    from swarm_ctl import extras, view

    extras.check("view")

    if not 0 <= args.view_port < 65536:
        raise ConfigError(f"--view-port = {args.view_port}: must be 0 (OS-chosen) .. 65535")
    if args.run is not None:
        return view.serve_replay(args.run, args.view_port, args.config)
    return view.serve_live(args.config, run_dir=args.run_dir, swarm_id=args.swarm_id,
                       port_offset=args.port_offset, instance=args.instance,
                       connect=args.connect, zenoh_config=args.zenoh_config,
                       port=args.view_port)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    ap = argparse.ArgumentParser(
        prog="swarm-ctl",
        description="Robust optimal consensus control (INESO + actor-critic) for UAV swarms.",
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    for add in (_simulate_parser, _reproduce_parser, _sweep_parser, _agent_parser,
                _launch_parser, _view_parser, _merge_hosts_parser, _export_parser):  # fmt: skip
        add(sub)
    return ap


def _simulate_parser(sub: Any) -> None:
    """simulate [CONFIG]: the in-process reference simulation."""
    s = sub.add_parser("simulate", help="in-process reference simulation")
    s.add_argument("config", nargs="?", help="scenario TOML (default configs/paper.toml)")
    s.add_argument("--out", type=Path,
                   help="output folder (default: a new runs/simulate/<scenario>/<UTC time>/)")  # fmt: skip
    s.add_argument("--wire-float32", action="store_true", default=None,
                   help="round measurements and commands to float32 as MAVLink does")  # fmt: skip
    s.add_argument("--duration", type=float, help="override the run length (s)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--safety", type=float, metavar="R",
                   help="separation layer radius r (m) over [safety] min_separation_m; 0: off "
                        "(default: the scenario's: off for the paper, 1 m for --count)")  # fmt: skip
    _swarm_args(s)


def _reproduce_parser(sub: Any) -> None:
    """reproduce [CONFIG]: the paper's tables and figures beside ours."""
    r = sub.add_parser("reproduce", help="Tables 1-2 and Figures 3-8 of the paper, beside ours")
    r.add_argument("config", nargs="?", help="scenario TOML (default configs/paper.toml)")
    r.add_argument("--out", type=Path,
                   help="output folder (default: a new runs/reproduce/<scenario>/<UTC time>/)")  # fmt: skip
    r.add_argument("--trials", type=int, help="number of seeded trials (default from config)")
    r.add_argument("--duration", type=float, help="override the run length (s)")
    r.add_argument("--scheduler", help="Dask scheduler address, or 'serial' (default: a local "
                   "cluster)")  # fmt: skip
    r.add_argument("--workers", type=int, help="local Dask workers (default: the CPU count)")


def _sweep_parser(sub: Any) -> None:
    """sweep SPEC: a grid of reference simulations."""
    sw = sub.add_parser("sweep", help="a grid of reference simulations on Dask, one CSV")
    sw.add_argument("spec", help="sweep spec TOML (see swarm_ctl/sweep.py)")
    sw.add_argument("--out", type=Path,
                    help="output folder (default: a new runs/sweep/<spec name>/<UTC time>/)")  # fmt: skip
    sw.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786), or 'serial' "
                    "(default: a local cluster)")  # fmt: skip
    sw.add_argument("--workers", type=int, help="local Dask workers (default: the CPU count)")


def _agent_parser(sub: Any) -> None:
    """agent CONFIG --id I: one agent process."""
    a = sub.add_parser("agent", help="one agent process (follower or, with --id 0, leader)")
    a.add_argument("config", help="scenario TOML")
    a.add_argument("--id", required=True,
                   help="agent id: 0 = leader, 1..n followers; a list (1,2,5) or a range (1-4) "
                   "flies those agents in one process")  # fmt: skip
    a.add_argument("--vehicle", help="MAVLink connection string (default udpin:127.0.0.1:"
                   "<swarm.api_port_base + id>), e.g. udpin:0.0.0.0:14550, /dev/ttyACM0,57600")  # fmt: skip
    a.add_argument("--run-dir", type=Path, help="write agent<ID>.csv/.json here")
    a.add_argument("--realtime", action="store_true", help="act on the newest data, never wait")
    a.add_argument("--rejoin", action="store_true",
                   help="restarted agent: resume the vehicle in the air, restore the last weight "
                   "checkpoint, append to the log, join at the current tick")  # fmt: skip


def _launch_parser(sub: Any) -> None:
    """launch [CONFIG]: the SITL and the agents' processes."""
    la = sub.add_parser("launch", help="SITL + one process per agent over Zenoh (main job)")
    la.add_argument("config", nargs="?", help="scenario TOML (default configs/paper.toml)")
    la.add_argument("--out", type=Path,
                    help="run folder (default: a new runs/<scenario>/<UTC time>/, see latest)")  # fmt: skip
    la.add_argument("--realtime", action="store_true", help="wall-clock SITL instead of lock-step")
    la.add_argument("--duration", type=float, help="override the run length (s)")
    la.add_argument("--personality", choices=("ardupilot", "px4"), help="override the autopilot")
    la.add_argument("--instance", type=int, default=0, metavar="N",
                    help="run beside other swarms: every port + 100·N, 1000·N from 32 vehicles (like sim_vehicle.py -I N)")  # fmt: skip
    la.add_argument("--port-offset", type=int, default=0, help="shift every port by this much")
    la.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    la.add_argument("--agents-per-process", default="auto", metavar="K",
                    help="fly K agents per process, their followers (from 4) stepped as one batch; "
                    "default auto: one process per CPU it may use but one (on two CPUs: one for "
                    "all); 1: one process per agent, the shape of a real deployment")  # fmt: skip
    la.add_argument("--safety", type=float, metavar="R",
                    help="separation layer radius r (m) over [safety] min_separation_m; 0: off "
                    "(docs/safety.md)")  # fmt: skip
    la.add_argument("--restart-sitl", type=int, default=0, metavar="N",
                    help="restart the SITL up to N times if it dies mid-run (agents reconnect)")  # fmt: skip
    _swarm_args(la)
    la.add_argument("--host", metavar="NAME",
                    help="run only this host's share of a swarm split over hosts ([[hosts]] in "
                    "the scenario; docs/launch.md)")  # fmt: skip
    la.add_argument("--view", action="store_true",
                    help="serve a live web view of the swarm on 127.0.0.1 (see docs/view.md)")  # fmt: skip
    la.add_argument("--view-port", type=int, default=0, metavar="P",
                    help="the view's port (default 0: an OS-chosen port; the URL is printed)")  # fmt: skip


def _view_parser(sub: Any) -> None:
    """view [RUN_DIR]: the web view, live or a replay."""
    vw = sub.add_parser("view", help="web view: attach to a running swarm, or replay RUN_DIR")
    vw.add_argument("run", nargs="?", type=Path, metavar="RUN_DIR",
                    help="replay this finished run (with a time slider) instead of attaching")  # fmt: skip
    vw.add_argument("--config", help="scenario of the running swarm, or of a RUN_DIR without "
                    "scenario.toml (default configs/paper.toml)")  # fmt: skip
    vw.add_argument("--run-dir", type=Path,
                    help="the running swarm's run directory (its scenario; injected d from its "
                    "plant log)")  # fmt: skip
    vw.add_argument("--swarm-id", help="override the scenario's swarm.swarm_id")
    vw.add_argument("--port-offset", type=int, default=0, help="the swarm's --port-offset")
    vw.add_argument("--instance", type=int, default=0, metavar="N",
                    help="the swarm's launch --instance (its ports)")  # fmt: skip
    vw.add_argument("--connect", action="append", metavar="ENDPOINT",
                    help="Zenoh endpoint to connect to, e.g. a router's tcp/10.0.0.1:7447 "
                    "(repeatable; default: the local agents' listeners)")  # fmt: skip
    vw.add_argument("--zenoh-config", help="Zenoh JSON5 config of the viewer's session")
    vw.add_argument("--view-port", type=int, default=0, metavar="P",
                    help="port on 127.0.0.1 (default 0: OS-chosen; the URL is printed)")  # fmt: skip


def _merge_hosts_parser(sub: Any) -> None:
    """merge-hosts OUT DIR...: the run folders of a multi-host launch merged."""
    mh = sub.add_parser("merge-hosts", help="merge the run folders of a multi-host launch")
    mh.add_argument("out", type=Path, metavar="OUT", help="the merged run folder")
    mh.add_argument("dirs", type=Path, nargs="+", metavar="DIR",
                    help="every host's run folder (one of them with the SITL's sitl/)")  # fmt: skip
    mh.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def _export_parser(sub: Any) -> None:
    """export RUN_DIR --mcap: a finished run as MCAP."""
    ex = sub.add_parser("export", help="export a finished run (MCAP for Foxglove/PlotJuggler)")
    ex.add_argument("run", type=Path, metavar="RUN_DIR", help="a run directory (trajectory.csv)")
    ex.add_argument("--mcap", action="store_true", required=True,
                    help="write RUN_DIR/run.mcap (or --out)")  # fmt: skip
    ex.add_argument("--out", type=Path, help="output file (default RUN_DIR/run.mcap)")
    ex.add_argument("--every", type=int, default=1, metavar="N",
                    help="keep every N-th control step (default 1: all)")  # fmt: skip


def _simulate_cmd(args: argparse.Namespace) -> int:
    from swarm_ctl.report import diverged

    m = simulate_main(args.config, args.out, args.wire_float32, args.duration,
                      not args.no_figures, count=args.count, topology=args.topology,
                      seed=args.seed, formation=args.formation, safety_m=args.safety)  # fmt: skip
    return EXIT_DIVERGED if diverged(m) else 0


def _reproduce_cmd(args: argparse.Namespace) -> int:
    from swarm_ctl import extras
    from swarm_ctl.reproduce import reproduce

    extras.check("sweep")
    extras.check("figures")
    if args.trials is not None and args.trials < 1:
        raise ConfigError(f"--trials = {args.trials}: must be >= 1")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers = {args.workers}: must be >= 1")
    reproduce(args.config, args.out, args.trials, duration_s=args.duration,
              scheduler=args.scheduler, workers=args.workers)  # fmt: skip
    return 0


def _sweep_cmd(args: argparse.Namespace) -> int:
    from swarm_ctl import extras
    from swarm_ctl.sweep import sweep

    extras.check("sweep")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers = {args.workers}: must be >= 1")
    sweep(args.spec, args.out, args.scheduler, args.workers)
    return 0


def _agent_cmd(args: argparse.Namespace) -> int:
    return agent_main(args.config, args.id, args.vehicle, args.run_dir, args.realtime, args.rejoin)


def _merge_hosts_cmd(args: argparse.Namespace) -> int:
    from swarm_ctl import extras, report
    from swarm_ctl.launch import merge_hosts

    if not args.no_figures:
        extras.check("figures")
    m = merge_hosts(args.out, args.dirs, figures=not args.no_figures)
    print(f"{m['scenario']}: {m['steps']} steps from {len(args.dirs)} hosts")
    print_summary(m)
    print(f"  wrote {args.out}/ (trajectory.csv, metrics.json)")
    print(report.verdict_line(m))
    return 0


def _export_cmd(args: argparse.Namespace) -> int:
    from swarm_ctl import extras
    from swarm_ctl.export import export_mcap

    extras.check("view")
    path = export_mcap(args.run, args.out, every=args.every)
    print(f"wrote {path}")
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "simulate": _simulate_cmd,
    "reproduce": _reproduce_cmd,
    "sweep": _sweep_cmd,
    "agent": _agent_cmd,
    "launch": launch_main,
    "merge-hosts": _merge_hosts_cmd,
    "view": view_main,
    "export": _export_cmd,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script: the sub-command's exit status; 2 (one line on
    stderr, no traceback) for a user's mistake, 130 when interrupted."""
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.cmd](args)
    except ConfigError as exc:
        print(f"swarm-ctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarm-ctl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def run() -> None:
    """The console script (``swarm-ctl``, ``python -m swarm_ctl``): ``main`` and the process's
    exit (``swarm_common.stopping.exit_process``: without the interpreter's finalization once
    Zenoh has been used; ``main`` itself returns, for callers in-process)."""
    from swarm_common.stopping import exit_process

    exit_process(main())


if __name__ == "__main__":
    run()
