"""``launch()``: one launched run from the scenario to its metrics: the checks before anything
starts, the run folder's files, the flight under the supervisor, and the merged results."""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from swarm_ctl import config, fabric, hosts, ports, report, runs
from swarm_ctl.config import ConfigError, HostShare, Scenario
from swarm_ctl.launch.merge import merge
from swarm_ctl.launch.outcome import attack_counters, lockstep_counters
from swarm_ctl.launch.prepare import (
    check_launchable,
    clear_previous_run,
    per_process,
    scenario_data,
)
from swarm_ctl.launch.sitl_setup import write_sitl_toml
from swarm_ctl.launch.supervisor import Launcher
from swarm_ctl.launch.watch import watch


def launch(
    cfg: str | Path | None = None,
    out: Path | None = None,
    *,
    realtime: bool = False,
    duration_s: float | None = None,
    port_offset: int = 0,
    instance: int = 0,
    personality: str | None = None,
    overrides: dict | None = None,
    figures: bool = True,
    quiet: bool = False,
    restart_sitl: int = 0,
    count: int | None = None,
    topology: str = "random",
    seed: int = 0,
    formation: str = "wedge",
    view_port: int | None = None,
    host: str | None = None,
    agents_per_process: int | str = 1,
) -> dict:
    """Run the swarm; returns the run's metrics (``failed`` lists failed processes, ``out``
    the run folder, ``interrupted_at_s`` is set after Ctrl-C / SIGTERM).

    ``out`` None: a new ``runs/<scenario>/<UTC time>/`` folder (and ``latest``). Raises
    ConfigError (nothing started) for a bad scenario, a folder in use or a port taken.
    ``view_port`` (not None): also serve the live web view on 127.0.0.1 (0: an OS-chosen port)
    and print ``view: <url>`` before the agents start (``swarm_ctl.view``).
    ``host``: run only that host's share of a swarm split over hosts (``[[hosts]]``,
    swarm_ctl.hosts): its agents, and the SITL and/or the router if it says so.
    ``agents_per_process`` K: each agent process flies K agents (their followers stepped as
    one batch from four on, docs/scale.md); 1, one process per agent (this function's
    default, so that a caller pins its shape); "auto", the command's default: ``process_shape``
    of the agents and the CPUs the launcher may use (swarm_common.cpus; on two CPUs one
    process for all agents).
    """
    src, data = scenario_data(
        cfg,
        duration_s=duration_s,
        personality=personality,
        overrides=overrides,
        port_offset=port_offset,
        instance=instance,
        count=count,
        topology=topology,
        seed=seed,
        formation=formation,
    )
    sc = config.parse(data, str(src))  # validate before anything starts
    config.check_ports(sc)
    share = hosts.share_of(sc, host)
    k = per_process(agents_per_process, sc, share)
    check_launchable(sc, share, view_port, figures)
    port_lock = ports.PortLock(sc, instance, share).acquire()  # two launches never share a port
    try:
        ports.check_free(sc, instance, share)
        out, lock = runs.open_run_dir(out, sc.name)
    except BaseException:
        port_lock.release()
        raise
    try:
        sc = prepare_folder(out, src, data, sc, realtime, share)
        runner = Launcher(out / "scenario.toml", sc, out, realtime, quiet, restart_sitl, share, k)
        return fly(runner, figures, view_port)
    finally:
        lock.release()
        port_lock.release()


def prepare_folder(
    out: Path, src: Path, data: dict, sc: Scenario, realtime: bool, share: HostShare | None
) -> Scenario:
    """The run folder's files before anything starts: an earlier run's removed, a throw-away
    PKI (``zenoh_tls`` without a ``zenoh_tls_dir``), ``scenario.toml`` as run and, where the
    SITL runs, ``sitl.toml``; returns the scenario as run (with the PKI's folder)."""
    clear_previous_run(out)
    (out / "logs").mkdir(exist_ok=True)
    if sc.swarm.zenoh_tls and not sc.swarm.zenoh_tls_dir:
        from transports.zenoh_security import make_local_pki

        try:
            make_local_pki(out / "pki", sc.swarm.swarm_id, range(sc.n + 1))
        except (RuntimeError, OSError) as exc:
            raise ConfigError(f"swarm.zenoh_tls = true: cannot make certificates: {exc}") from None
        data = config.merge(data, {"swarm": {"zenoh_tls_dir": str(out / "pki")}})
        sc = config.parse(data, str(src))
    fabric.check(sc, share)  # every session config builds (files, endpoints) before anything starts
    (out / "scenario.toml").write_text(f"# resolved from {src}\n" + config.dump_toml(data))
    write_sitl_toml(sc, out, realtime, runs_sitl=share is None or share.sitl)
    return sc


class Abort(KeyboardInterrupt):
    """The second Ctrl-C / SIGTERM: stop everything at once (a KeyboardInterrupt, so that one
    arriving while the processes are being stopped still ends with status 130)."""


@contextlib.contextmanager
def interrupts(runner: Launcher) -> Iterator[None]:
    """While the run lasts: the first SIGINT / SIGTERM sets ``runner.interrupted`` (the agents
    land), a second raises ``Abort``; the previous handlers afterwards."""
    signals = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.getsignal(s) for s in signals}

    def on_signal(signum: int, frame: object) -> None:
        if runner.interrupted:
            raise Abort
        runner.interrupted = True
        if not runner.quiet:
            sys.stderr.write(
                "\nlaunch: interrupted: the agents land their vehicles "
                "(Ctrl-C again to stop at once)\n"
            )

    for s in signals:  # installed even where SIGINT was ignored (a backgrounded launcher)
        signal.signal(s, on_signal)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def fly(runner: Launcher, figures: bool, view_port: int | None) -> dict:
    """Start, watch and stop the run's processes, then merge what they wrote."""
    out = runner.out
    t0 = time.monotonic()
    failed: list[str] = []
    landed = None
    with interrupts(runner):
        try:
            if view_port is not None:
                runner.start_view(view_port)
            runner.start()
            announce(runner)
            failed = watch(runner) if runner.started else []
            if runner.started and not failed and not runner.interrupted:
                failed += runner.wait_remote()  # the other hosts' agents still fly
            if runner.interrupted and runner.started:
                # flying or still setting up: the agents land, the SITL flies on until they have
                landed = runner.land_and_stop()
        except Abort:
            runner.stop_all(grace_s=1.0)
            report.write_json(
                {"failed": ["interrupted"], "aborted": True, "out": str(out)}, out / "metrics.json"
            )
            return {
                "failed": ["interrupted"],
                "aborted": True,
                "out": str(out),
                "interrupted_at_s": runner.t_sim,
                "exit_codes": {},
            }
        finally:
            runner.stop_all()
    return results(runner, failed, landed, time.monotonic() - t0, figures)


def announce(runner: Launcher) -> None:
    """The first line (stderr): what was launched, and the run folder."""
    sc, share, out = runner.sc, runner.share, runner.out
    if runner.quiet:
        return
    if share is not None:
        print(
            f"launched host {share.name}: agents {list(share.agents)}"
            + (", the SITL" if share.sitl else "")
            + (", the router" if share.router else "")
            + f"; run folder {out}",
            file=sys.stderr,
        )
        return
    n_procs = len(runner.agents)
    procs = f" in {n_procs} process{'es' * (n_procs > 1)}" if runner.agents_per_process > 1 else ""
    print(
        f"launched SITL + {sc.n + 1} agents{procs} "
        f"({'real time' if runner.realtime else 'lock-step'}, {sc.vehicle.personality}); "
        f"run folder {out}",
        file=sys.stderr,
    )


def results(
    runner: Launcher, failed: list[str], landed: bool | None, wall: float, figures: bool
) -> dict:
    """The run's metrics (``metrics.json``, and ``processes.json``): the processes' exit codes
    and counters, and, if the SITL and every agent logged, the merged trajectory and figures."""
    sc, out, share, realtime = runner.sc, runner.out, runner.share, runner.realtime
    status = {c.name: c.proc.returncode for c in runner.children}
    result: dict = {"failed": failed, "exit_codes": status, "wall_s": wall, "out": str(out)}
    if runner.interrupted:
        result["interrupted_at_s"] = runner.t_sim
        result["landed"] = landed
    # which processes ended abnormally, written whatever happens next
    report.write_json(
        {"exit_codes": status, "abnormal": sorted(set(failed)), "interrupted": runner.interrupted},
        out / "processes.json",
    )
    agents = {}
    for i in runner.agent_ids:
        p = out / f"agent{i}.json"
        if p.exists():
            agents[str(i)] = json.loads(p.read_text())
    result["agents"] = agents
    result["geofence_breaches"] = report.geofence_breaches(agents)
    budget = runner.cpu.per_tick()
    if budget is not None:
        result["cpu_per_tick"] = budget
    result.update(attack_counters(out, agents))
    if not realtime:
        result.update(lockstep_counters(out, agents, sc.vehicle.frame))
    ran = (out / "sitl" / "plant.csv").exists() and all(
        (out / f"agent{i}.csv").exists() for i in range(sc.n + 1)
    )
    sitl_lost = "sitl" in failed and runner.sitl.proc.returncode != 0
    if share is not None:
        result["host"] = share.name  # a host's share: swarm-ctl merge-hosts merges the folders
    if ran and not sitl_lost:
        m = merged_metrics(runner, result, agents, figures)
        if m is not None:
            return m
    report.write_json(result, out / "metrics.json")
    return result


def merged_metrics(runner: Launcher, result: dict, agents: dict, figures: bool) -> dict | None:
    """trajectory.csv, metrics.json and the figures of the merged run (None: no common tick)."""
    sc, out = runner.sc, runner.out
    res = merge(sc, out, interrupted=runner.interrupted)
    if res is None:
        return None
    report.write_trajectory_csv(report.trajectory_table(res), out / "trajectory.csv")
    m = report.run_metrics(res)
    m.update(result)
    m["realtime"] = runner.realtime
    m["sim_s"] = res.t_s.size * sc.dt_s
    if runner.interrupted:
        m["interrupted_at_s"] = m["sim_s"]  # the last tick every agent flew
    m["loop_wall_s"] = max((a.get("loop_s") or 0) for a in agents.values()) if agents else 0.0
    if m["loop_wall_s"]:
        m["real_time_factor"] = m["sim_s"] / m["loop_wall_s"]
    m["figures"] = [p.name for p in report.run_figures(res, out)] if figures else []
    report.write_json(m, out / "metrics.json")
    return m
