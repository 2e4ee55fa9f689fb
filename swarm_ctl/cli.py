"""The ``swarm-ctl`` command line: thin argparse shells over typed functions.

User mistakes (bad config, missing file) print one line and exit with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from swarm_ctl.config import ConfigError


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
) -> dict:
    """Run the reference simulation and write trajectory.csv, metrics.json and figures.

    ``out`` None: a new ``runs/simulate/<scenario>/<UTC time>/`` folder. Returns the metrics
    (``out`` the folder); the last line printed is the consensus verdict."""
    from swarm_ctl import config, report, runs, sim
    from swarm_ctl.launch import scenario_data

    src, data = scenario_data(cfg, duration_s=duration_s, count=count, topology=topology,
                              seed=seed, formation=formation)  # fmt: skip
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
        report.write_trajectory_csv(report.trajectory_table(res), out / "trajectory.csv")
        m = report.run_metrics(res)
        m["wire_float32"] = sc.wire_float32 if wire_float32 is None else wire_float32
        m["figures"] = [p.name for p in report.run_figures(res, out)] if figures else []
        m["out"] = str(out)
        report.write_json(m, out / "metrics.json")
    finally:
        lock.release()
    print_summary(m)
    dt = time.perf_counter() - t0
    wrote = "trajectory.csv, metrics.json" + (", figures" if m["figures"] else ", no figures")
    print(f"  wrote {out}/ ({wrote}) in {dt:.1f} s")
    print(report.verdict_line(m))
    return m


def print_summary(m: dict) -> None:
    """The metric lines of a finished run (simulated or launched), before the verdict."""
    from swarm_ctl import report

    c = m["consensus_metrics"]
    if m["diverged_at_s"] is not None:
        print(f"  DIVERGED: state non-finite at t = {m['diverged_at_s']:.3f} s")
        return
    print(f"  steady error {c['ss_pos_m']:.4f} m / {c['ss_ori_rad']:.4f} rad, overshoot "
          f"{c['overshoot_pct']:.1f} %, guard resets {sum(m['guard_resets'])}")  # fmt: skip
    o = m["observer_metrics"]["1"]
    if math.isfinite(o["steady"]):
        print(f"  UAV1 observer: MSE {o['mse']:.4f}, steady RMS {o['steady']:.4f}, "
              f"converged {o['conv_s']:.2f} s")  # fmt: skip
    else:
        print(f"  UAV1 observer: MSE {o['mse']:.4f} (the run is shorter than the 10 s "
              "after which the steady RMS is taken)")  # fmt: skip
    if m.get("missed_ticks"):
        print(f"  {m['missed_ticks']} of {m['steps']} ticks not recorded (real time), left out")
    f = m["formation"]
    if f["preset"] == "none":
        print("  formation: none (δ = 0: every follower converges onto the leader, as in the "
              "paper)")  # fmt: skip
    else:
        print(f"  formation: {f['preset']}, {f['layers']} altitude layer(s) "
              f"{f['layer_step_m']:g} m apart")  # fmt: skip
    ff = (f"; relative to the feed-forward {c['J_ff_disc']:.1f} / {c['J_ff_undisc']:.1f}"
          if "J_ff_disc" in c else "")  # fmt: skip
    print(f"  cost (30): paper's discounted {c['J_disc']:.1f}, undiscounted "
          f"{c['J_undisc']:.1f}{ff}")  # fmt: skip
    lm, lc = m.get("learning_metrics") or {}, m["learning"]
    if lm:  # the reference simulation records the weights; a launched run does not
        print(
            f"  learning {'on' if lc['enabled'] else 'off (frozen)'}, init {lc['init']} "
            f"(actor x{lc['actor_gain_scale']:g}, critic x{lc['critic_scale']:g}); final distance"
            " to Riccati actor/critic, excess cost: "
            + ", ".join(
                f"UAV{i} {v['actor_dist']:.2f}/{v['critic_dist']:.2f}, {v['excess_cost']:.3f}"
                for i, v in lm.items()
            )
        )
    print("  " + report.separation_line(m))


AGENT_UNCONNECTED_STOP_S = 5.0  # an agent stopped before it reached its vehicle ends by then


def parse_ids(text: str, n: int, name: str = "--id") -> list[int]:
    """Agent ids from ``3``, ``1,2,5`` or ``1-4`` (0 = leader, 1..n followers)."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            ids += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError:
        raise ConfigError(
            f"{name} = {text!r}: give an id, a list (1,2,5) or a range (1-4)"
        ) from None
    if any(not 0 <= i <= n for i in ids):
        raise ConfigError(f"{name} = {text}: must be 0 (leader) .. {n}")
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{name} = {text}: an agent listed twice")
    return ids


def agent_main(
    cfg: str,
    agent_ids: int | str,
    vehicle_url: str | None,
    run_dir: Path | None,
    realtime: bool,
    rejoin: bool = False,
) -> int:
    """One agent process (or one process flying several agents, ``--id 1-4``): per agent its
    vehicle link, its Zenoh transport (own identity, keys and logs), one control loop."""
    import os
    from contextlib import ExitStack
    from dataclasses import asdict

    from swarm_common.stopping import STOP_DEADLINE_S, StopOnSignal
    from swarm_ctl import config, fabric
    from swarm_ctl.agent import Agent, AgentError, fly
    from swarm_ctl.hosts import agent_address
    from swarm_ctl.vehicle_link import LinkError, MavlinkVehicleLink, agent_source_system
    from transports import make_transport
    from transports.local import LocalExchange, SplitTransport

    sc = config.load(cfg)
    ids = parse_ids(str(agent_ids), sc.n)
    if vehicle_url is not None and len(ids) > 1:
        raise ConfigError("--vehicle: one connection string is for one agent (--id I)")
    sw = sc.swarm
    signing_secret = None
    from swarm_common.keys import vehicle_key

    if sw.signing_secret_file:
        from swarm_common import keys

        try:
            signing_secret = keys.load_secret(sw.signing_secret_file)
        except (keys.SigningKeyError, OSError) as exc:
            raise ConfigError(f"swarm.signing_secret_file: {exc}") from None
    links: list = []
    name = f"agent {ids[0]}" if len(ids) == 1 else f"agents {','.join(map(str, ids))}"

    def stop_deadline_s() -> float:
        # an agent that has not reached its vehicle has nothing to hold or land: it only
        # closes its transport (milliseconds); one that has gets the launcher's grace
        connected = any(link.autopilot is not None for link in links)
        return STOP_DEADLINE_S if connected else AGENT_UNCONNECTED_STOP_S

    # SIGTERM / SIGINT: the agents stop (hold, land) and the process ends by the deadline
    # whatever it is stuck in (docs/shutdown.md)
    stopper = StopOnSignal(name, deadline_s=stop_deadline_s).install()
    stop = stopper.event
    agents: list = []
    exchange = LocalExchange() if len(ids) > 1 and not sw.degraded else None
    try:
        with ExitStack() as stack:
            for agent_id in ids:
                key = None if signing_secret is None else vehicle_key(signing_secret, agent_id + 1)
                # its host's address in a swarm split over hosts ([[hosts]]), else 127.0.0.1
                url = vehicle_url or (f"udpin:{agent_address(sc, agent_id)}:"
                                      f"{sw.api_port_base + agent_id}")  # fmt: skip
                # a real autopilot (and the real-time SITL) stamps ATTITUDE and
                # LOCAL_POSITION_NED apart; a vehicle silent for sample_timeout_s is taken for
                # gone (the control loop's own rule)
                link = MavlinkVehicleLink(url,
                                          target_system=agent_id + 1 if vehicle_url is None else None,
                                          source_system=agent_source_system(agent_id),
                                          pair_tolerance_ms=20 if realtime else 0,
                                          signing_key=key,
                                          silence_timeout_s=sw.sample_timeout_s or None)  # fmt: skip
                links.append(link)
                stack.callback(link.close)
                # the vehicle may be gone with whoever sent the signal (a launcher killed with
                # SIGKILL takes the SITL along): from then on no wait outlasts its silence timeout
                stopper.on_stop(link.stop_waiting)
                in_nb = [j for j, _ in sc.graph.in_neighbours(agent_id)] if agent_id > 0 else []
                # a process-mate's states are handed over in memory (transports.local); over a
                # degraded network (an experiment) every state takes the network's path
                local = [j for j in in_nb if j in ids] if exchange is not None else []
                in_nb = [j for j in in_nb if j not in local]
                # the mesh, a star over a router, or a Zenoh config file; TLS + ACL with each
                # (fabric.py); a restarted agent is declared alive only once it flies (announce)
                tkw = {"swarm_id": sw.swarm_id, "agent_id": agent_id, "in_neighbours": in_nb,
                       "config": fabric.agent_config(sc, agent_id), "announce": not rejoin}  # fmt: skip
                tr = stack.enter_context(make_transport("zenoh", **tkw))
                if exchange is not None:
                    # an agent whose out-neighbours all fly here publishes remotely (for
                    # monitors) once its setpoint is out, not inside the tick
                    outside = any(j not in ids for j in sc.graph.out_neighbours(agent_id))
                    tr = SplitTransport(tr, exchange, local, remote_readers=outside)
                    stack.callback(tr.close)
                if sw.degraded:  # an experiment on a bad network (closing it closes zt too)
                    tr = make_transport("degraded", inner=tr, loss_prob=sw.link_loss,
                                        delay_s=sw.link_delay_s, jitter_s=sw.link_jitter_s,
                                        reorder_prob=sw.link_reorder,
                                        seed=sw.link_seed * 1000 + agent_id)  # fmt: skip
                agents.append(Agent(sc, agent_id, link, tr, realtime=realtime, log_dir=run_dir,
                                    stop=stop, rejoin=rejoin))  # fmt: skip
            prof_dir = os.environ.get("SWARM_CTL_PROFILE_DIR")  # developer aid: cProfile dumps
            if prof_dir:
                import cProfile

                with cProfile.Profile() as prof:
                    summaries = fly(agents)
                prof.dump_stats(Path(prof_dir) / f"agent{ids[0]}.prof")
            else:
                summaries = fly(agents)
            summary_d = []
            for agent, summary in zip(agents, summaries, strict=True):
                d = asdict(summary)
                d["transport"] = {"received": agent.tr.stats.received,
                                  "dropped": agent.tr.stats.dropped}  # fmt: skip
                d["link"] = dict(agent.link.stats)
                # in-neighbours in this process: their states handed over in memory
                d["in_process_neighbours"] = sorted(agent.tr.local_neighbours)
                summary_d.append(d)
    except (AgentError, LinkError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 1
    if run_dir is not None:
        from swarm_ctl.report import write_json

        for agent_id, d in zip(ids, summary_d, strict=True):
            write_json(d, run_dir / f"agent{agent_id}.json")  # atomic: never half a file
    for agent_id, summary in zip(ids, summaries, strict=True):
        print(f"agent {agent_id}: {summary.steps} steps, missing-neighbour ticks "
              f"{summary.missing_neighbour_ticks}, latency p50 "
              f"{summary.latency_p50_s * 1e3:.2f} ms")  # fmt: skip
    return 0


EXIT_FAILED, EXIT_DIVERGED, EXIT_ATTACKED, EXIT_INTERRUPTED = 1, 3, 4, 130


def launch_main(args: argparse.Namespace) -> int:
    """The launcher command. Exit status: 0 a run that finished (consensus reached or not),
    1 a process failed, 3 the run diverged, 4 neighbours were locked out, 130 interrupted."""
    from swarm_ctl import report
    from swarm_ctl.launch import describe_failure, launch

    m = launch(args.config, args.out, realtime=args.realtime, duration_s=args.duration,
               port_offset=args.port_offset, instance=args.instance,
               personality=args.personality, figures=not args.no_figures,
               restart_sitl=args.restart_sitl, count=args.count, topology=args.topology,
               seed=args.seed, formation=args.formation,
               view_port=args.view_port if args.view else None, host=args.host,
               agents_per_process=args.agents_per_process)  # fmt: skip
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
    rtf = f" (control loop RTF {m['real_time_factor']:.2f}x)" if m.get("real_time_factor") else ""
    print(f"{m['scenario']}: {m['steps']} steps in {m['wall_s']:.1f} s wall{rtf}")
    if interrupted:
        landed = "all vehicles landed and disarmed" if m.get("landed") else "NOT all seen landed"
        print(f"  interrupted at t = {m['interrupted_at_s']:.2f} s ({landed}); the metrics "
              "cover what was flown")  # fmt: skip
    print_summary(m)
    print("  " + report.attacks_line(m))
    ls = report.lockstep_line(m)
    if ls:
        print("  " + ls)
    cpu = report.cpu_line(m)
    if cpu:
        print("  " + cpu)
    locked = report.lockout_line(m)
    if locked:
        print("  " + locked)
    uncontrolled = report.uncontrolled_line(m)
    if uncontrolled:
        print("  " + uncontrolled)
    wrote = "trajectory.csv, metrics.json" + (", figures" if m["figures"] else ", no figures")
    print(f"  wrote {out}/ ({wrote}, logs/, sitl/)")
    print(report.verdict_line(m))
    if interrupted:
        return EXIT_INTERRUPTED
    if failed:
        return EXIT_FAILED
    if report.diverged(m):
        return EXIT_DIVERGED
    if locked:
        return EXIT_ATTACKED
    return 0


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
    from swarm_ctl import view

    if not 0 <= args.view_port < 65536:
        raise ConfigError(f"--view-port = {args.view_port}: must be 0 (OS-chosen) .. 65535")
    if args.run is not None:
        return view.serve_replay(args.run, args.view_port, args.config)
    from swarm_ctl import ports

    offset = args.port_offset + ports.instance_offset(args.instance)
    return view.serve_live(args.config, run_dir=args.run_dir, swarm_id=args.swarm_id,
                       port_offset=offset, connect=args.connect,
                       zenoh_config=args.zenoh_config, port=args.view_port)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    ap = argparse.ArgumentParser(
        prog="swarm-ctl",
        description="Robust optimal consensus control (INESO + actor-critic) for UAV swarms.",
    )
    sub = ap.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("simulate", help="in-process reference simulation")
    s.add_argument("config", nargs="?", help="scenario TOML (default configs/paper.toml)")
    s.add_argument("--out", type=Path,
                   help="output folder (default: a new runs/simulate/<scenario>/<UTC time>/)")  # fmt: skip
    s.add_argument("--wire-float32", action="store_true", default=None,
                   help="round measurements and commands to float32 as MAVLink does")  # fmt: skip
    s.add_argument("--duration", type=float, help="override the run length (s)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    _swarm_args(s)

    r = sub.add_parser("reproduce", help="Tables 1-2 and Figures 3-8 of the paper, beside ours")
    r.add_argument("config", nargs="?", help="scenario TOML (default configs/paper.toml)")
    r.add_argument("--out", type=Path,
                   help="output folder (default: a new runs/reproduce/<scenario>/<UTC time>/)")  # fmt: skip
    r.add_argument("--trials", type=int, help="number of seeded trials (default from config)")
    r.add_argument("--duration", type=float, help="override the run length (s)")
    r.add_argument("--scheduler", help="Dask scheduler address, or 'serial' (default: a local "
                   "cluster)")  # fmt: skip
    r.add_argument("--workers", type=int, help="local Dask workers (default: the CPU count)")
    sw = sub.add_parser("sweep", help="a grid of reference simulations on Dask, one CSV")
    sw.add_argument("spec", help="sweep spec TOML (see swarm_ctl/sweep.py)")
    sw.add_argument("--out", type=Path,
                    help="output folder (default: a new runs/sweep/<spec name>/<UTC time>/)")  # fmt: skip
    sw.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786), or 'serial' "
                    "(default: a local cluster)")  # fmt: skip
    sw.add_argument("--workers", type=int, help="local Dask workers (default: the CPU count)")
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

    la = sub.add_parser("launch", help="SITL + one process per agent over Zenoh (main job)")
    la.add_argument("config", nargs="?", help="scenario TOML (default configs/paper.toml)")
    la.add_argument("--out", type=Path,
                    help="run folder (default: a new runs/<scenario>/<UTC time>/, see latest)")  # fmt: skip
    la.add_argument("--realtime", action="store_true", help="wall-clock SITL instead of lock-step")
    la.add_argument("--duration", type=float, help="override the run length (s)")
    la.add_argument("--personality", choices=("ardupilot", "px4"), help="override the autopilot")
    la.add_argument("--instance", type=int, default=0, metavar="N",
                    help="run beside other swarms: every port + 100·N (like sim_vehicle.py -I N)")  # fmt: skip
    la.add_argument("--port-offset", type=int, default=0, help="shift every port by this much")
    la.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    la.add_argument("--agents-per-process", default="1", metavar="K",
                    help="fly K agents per process, their followers (from 4) stepped as one batch; "
                    "auto: one process per CPU it may use but one (on two CPUs: one for all); "
                    "default 1: one process per agent")  # fmt: skip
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

    mh = sub.add_parser("merge-hosts", help="merge the run folders of a multi-host launch")
    mh.add_argument("out", type=Path, metavar="OUT", help="the merged run folder")
    mh.add_argument("dirs", type=Path, nargs="+", metavar="DIR",
                    help="every host's run folder (one of them with the SITL's sitl/)")  # fmt: skip
    mh.add_argument("--no-figures", action="store_true", help="skip the PNG figures")

    ex = sub.add_parser("export", help="export a finished run (MCAP for Foxglove/PlotJuggler)")
    ex.add_argument("run", type=Path, metavar="RUN_DIR", help="a run directory (trajectory.csv)")
    ex.add_argument("--mcap", action="store_true", required=True,
                    help="write RUN_DIR/run.mcap (or --out)")  # fmt: skip
    ex.add_argument("--out", type=Path, help="output file (default RUN_DIR/run.mcap)")
    ex.add_argument("--every", type=int, default=1, metavar="N",
                    help="keep every N-th control step (default 1: all)")  # fmt: skip
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "simulate":
            m = simulate_main(args.config, args.out, args.wire_float32, args.duration,
                              not args.no_figures, count=args.count, topology=args.topology,
                              seed=args.seed, formation=args.formation)  # fmt: skip
            from swarm_ctl.report import diverged

            return EXIT_DIVERGED if diverged(m) else 0
        elif args.cmd == "reproduce":
            from swarm_ctl.reproduce import reproduce

            if args.trials is not None and args.trials < 1:
                raise ConfigError(f"--trials = {args.trials}: must be >= 1")
            if args.workers is not None and args.workers < 1:
                raise ConfigError(f"--workers = {args.workers}: must be >= 1")
            reproduce(args.config, args.out, args.trials, duration_s=args.duration,
                      scheduler=args.scheduler, workers=args.workers)  # fmt: skip
        elif args.cmd == "sweep":
            from swarm_ctl.sweep import sweep

            if args.workers is not None and args.workers < 1:
                raise ConfigError(f"--workers = {args.workers}: must be >= 1")
            sweep(args.spec, args.out, args.scheduler, args.workers)
        elif args.cmd == "agent":
            return agent_main(
                args.config, args.id, args.vehicle, args.run_dir, args.realtime, args.rejoin
            )
        elif args.cmd == "launch":
            return launch_main(args)
        elif args.cmd == "merge-hosts":
            from swarm_ctl import report
            from swarm_ctl.launch import merge_hosts

            m = merge_hosts(args.out, args.dirs, figures=not args.no_figures)
            print(f"{m['scenario']}: {m['steps']} steps from {len(args.dirs)} hosts")
            print_summary(m)
            print(f"  wrote {args.out}/ (trajectory.csv, metrics.json)")
            print(report.verdict_line(m))
        elif args.cmd == "view":
            return view_main(args)
        elif args.cmd == "export":
            from swarm_ctl.export import export_mcap

            path = export_mcap(args.run, args.out, every=args.every)
            print(f"wrote {path}")
    except ConfigError as exc:
        print(f"swarm-ctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarm-ctl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def run() -> None:
    """The console script (``swarm-ctl``, ``python -m swarm_ctl``): ``main`` and the process's
    exit (``swarm_common.stopping.exit_process``: without the interpreter's finalization once
    Zenoh has been used; ``main`` itself returns, for callers in-process)."""
    from swarm_common.stopping import exit_process

    exit_process(main())


if __name__ == "__main__":
    run()
