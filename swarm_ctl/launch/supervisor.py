"""The supervisor of one launched run: starts the router, the agents, the SITL and the view
in order, watches them (progress line, CPU budget, a process that dies), keeps the SITL and
the router up for other hosts' agents, and lands the swarm after an interrupt."""

from __future__ import annotations

import sys
import time
import tomllib
from pathlib import Path

from swarm_common.stopping import STOP_DEADLINE_S
from swarm_ctl import config, fabric
from swarm_ctl.config import ConfigError, HostShare, Scenario
from swarm_ctl.launch.children import (
    Child,
    ProcessGroup,
    last_line,
    plant_armed,
    tail_row,
    wait_for_line,
)
from swarm_ctl.launch.cpu import CpuBudget
from swarm_ctl.launch.watch import status


class Launcher:
    """Starts, watches and stops the processes of one launched run."""

    t_run: float  # monotonic time the first follower logged a tick; unset: still setting up

    def __init__(
        self,
        sc_path: Path,
        sc: Scenario,
        out: Path,
        realtime: bool,
        quiet: bool,
        restart_sitl: int = 0,
        share: HostShare | None = None,
        agents_per_process: int = 1,
    ) -> None:
        self.sc_path, self.sc, self.out = sc_path, sc, out
        self.agents_per_process = agents_per_process
        self.started = False  # every child of this host's share is started
        self.share = share  # this host's share of a split swarm (swarm_ctl.hosts), or None
        self.agent_ids = list(range(sc.n + 1)) if share is None else sorted(share.agents)
        self.runs_sitl = share is None or share.sitl
        # the followers whose logs this host's progress line reads
        self.followers = [i for i in self.agent_ids if i > 0] or [0]
        self.realtime, self.quiet = realtime, quiet
        self.sitl_restarts_left = restart_sitl
        self.procs = ProcessGroup(out)
        self.t0 = time.monotonic()
        self.interrupted = False  # set by the first Ctrl-C / SIGTERM
        self.t_sim = 0.0  # simulated time of the swarm's slowest follower (s since the start)
        self.cpu = CpuBudget()

    @property
    def children(self) -> list[Child]:
        """Every child started so far (SITL, router, agents, view)."""
        return self.procs.children

    def spawn(self, name: str, cmd: list[str]) -> Child:
        """Start child ``name`` (``ProcessGroup.spawn``)."""
        return self.procs.spawn(name, cmd)

    def start_router(self, listen: str, timeout_s: float = 30.0) -> None:
        """Start the swarm's Zenoh router (``transports.router``) listening on ``listen``
        with ``RUN/router.json5`` (TLS + ACL with zenoh_tls) and wait for its ``up`` line."""
        from transports.router import write_router_config

        path = write_router_config(self.out / "router.json5", fabric.router_config(self.sc, listen))
        self.router = self.spawn(
            "router",
            [
                sys.executable,
                "-m",
                "transports.router",
                "--config",
                str(path),
                "--watch-swarm",
                self.sc.swarm.swarm_id,
            ],
        )
        up = wait_for_line(
            self.router,
            lambda ln: ln.startswith("router ") and ln.endswith(" up"),
            timeout_s,
            poll_s=0.02,
        )
        if up is None:
            raise ConfigError(
                f"the Zenoh router on {listen} did not start: {last_line(self.router)}"
            )

    def start(self) -> None:
        # the router first (agents are its clients), then the agents: their imports take a
        # while, and the SITL's setup clock runs as soon as it starts (an agent's link simply
        # waits for the first HEARTBEAT)
        py = sys.executable
        if fabric.launches_router(self.sc, self.share):
            listen = fabric.router_endpoint(self.sc)
            assert listen is not None  # a launched router: a star
            self.start_router(listen)
        self.agents = []
        k = self.agents_per_process
        for g in range(0, len(self.agent_ids), k):
            ids = self.agent_ids[g : g + k]  # one process flies these agents (--id 1,2,3)
            cmd = [
                py,
                "-m",
                "swarm_ctl",
                "agent",
                str(self.sc_path),
                "--id",
                ",".join(map(str, ids)),
                "--run-dir",
                str(self.out),
            ]
            if self.realtime:
                cmd.append("--realtime")
            name = f"agent{ids[0]}" if len(ids) == 1 else f"agents{ids[0]}-{ids[-1]}"
            self.agents.append(self.spawn(name, cmd))
        self.wait_agents_ready()
        if self.interrupted:  # Ctrl-C while the agents started: no vehicle to fly or land
            return
        if self.runs_sitl:
            self.sitl = self.spawn("sitl", [py, "-m", "sitl_sim", str(self.out / "sitl.toml")])
        self.started = True

    def start_view(self, port: int, timeout_s: float = 60.0) -> str | None:
        """Start ``swarm-ctl view --run-dir OUT`` and print its ``view: <url>`` line once it
        listens (before the agents start, so the page sees the whole flight). A view that
        does not come up is reported; the swarm flies anyway (the view is passive)."""
        cmd = [
            sys.executable,
            "-m",
            "swarm_ctl",
            "view",
            "--run-dir",
            str(self.out),
            "--view-port",
            str(port),
        ]
        child = self.spawn("view", cmd)
        ln = wait_for_line(child, lambda ln: ln.startswith("view: http://"), timeout_s, 0.05)
        if ln is not None:
            print(ln, flush=True)
            return ln.removeprefix("view: ")
        sys.stderr.write(f"launch: the view did not start: {last_line(child)}\n")
        return None

    def wait_agents_ready(self) -> list[int]:
        """Pace the start-up: the SITL starts once every agent has imported, opened its
        transport and seen its neighbours alive (``agent<i>.ready``), so that its setup clock
        (faster than real time in lock-step) cannot run ahead of agents still starting on a
        busy machine. Stops waiting when an agent dies (``watch`` reports it) or after
        swarm.setup_timeout_s + 1 s per agent; returns the ids not ready."""
        deadline = time.monotonic() + self.sc.swarm.setup_timeout_s + 1.0 * len(self.agent_ids)
        waiting = list(self.agent_ids)
        while waiting and time.monotonic() < deadline and not self.interrupted:
            waiting = [i for i in waiting if not (self.out / f"agent{i}.ready").exists()]
            if any(c.proc.poll() is not None for c in self.agents):
                break
            time.sleep(0.05)  # polling child files, not a synchronisation of the run itself
        return waiting

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM every live child, SIGKILL what is left after the grace period."""
        self.procs.stop(self.children, grace_s)

    def restart_sitl(self, rc: int) -> None:
        """The SITL died (exit ``rc``) mid-run: start it again without the start barrier (the
        agents come back one by one and each joins when its vehicle is up again; the run is
        no longer deterministic)."""
        self.sitl_restarts_left -= 1
        sys.stderr.write(
            f"\nlaunch: the SITL died (exit {rc}); restarting it: the agents reconnect\n"
        )
        restart = self.out / "sitl.restart.toml"
        doc = tomllib.loads((self.out / "sitl.toml").read_text())
        doc["sitl"]["start_barrier_s"] = -1.0
        restart.write_text(config.dump_toml(doc))
        self.sitl = self.spawn("sitl.restart", [sys.executable, "-m", "sitl_sim", str(restart)])

    def remote_agents(self) -> list[int]:
        """The agents another host runs (a host's share of a split swarm)."""
        return sorted(set(range(self.sc.n + 1)) - set(self.agent_ids))

    def wait_remote(self, timeout_s: float | None = None) -> list[str]:
        """After this host's agents are done: keep the SITL and the router up for the other
        hosts' agents. The SITL host waits until the plant log has stepped past the last tick
        (every agent sent its last setpoint), the router host until no agent of the swarm
        holds a liveliness token; bounded by ``timeout_s`` (default 2 x sample_timeout_s +
        10 s). Returns what did not finish ("remote agents", "router clients")."""
        if not self.remote_agents():
            return []
        deadline = time.monotonic() + (timeout_s or 2 * self.sc.swarm.sample_timeout_s + 10.0)
        late = []
        if self.runs_sitl:
            last = round(self.sc.swarm.start_s / self.sc.dt_s) + self.sc.steps
            while time.monotonic() < deadline and self.sitl.proc.poll() is None:
                row = tail_row(self.out / "sitl" / "plant.csv")
                if row is not None and row[0].isdigit() and int(row[0]) >= last:
                    break
                time.sleep(0.05)  # polling the plant log the SITL appends to, bounded
            else:
                late.append("remote agents")
        router = getattr(self, "router", None)
        if router is not None:
            while time.monotonic() < deadline and router.proc.poll() is None:
                lines = [
                    ln
                    for ln in router.log.read_text(errors="replace").splitlines()
                    if ln.startswith("router: agents alive ")
                ]
                if lines and lines[-1] == "router: agents alive []":
                    break
                time.sleep(0.05)  # polling the router's log, bounded
            else:
                late.append("router clients")
        return late

    def land_and_stop(
        self, agent_grace_s: float = STOP_DEADLINE_S, land_timeout_s: float = 60.0
    ) -> bool:
        """After an interrupt: every agent stops (holds, lands), the SITL flies on until every
        vehicle is disarmed, then stops. True if all vehicles were seen disarmed. An agent
        still alive after ``agent_grace_s`` is killed (it would end itself then too:
        swarm_common.stopping)."""
        status(self)  # the simulated time reached, for the summary
        self.procs.stop(self.agents, agent_grace_s, min_wait_s=0.1)
        landed = False
        deadline = time.monotonic() + land_timeout_s
        while self.runs_sitl and self.sitl.proc.poll() is None and time.monotonic() < deadline:
            armed = plant_armed(self.out / "sitl" / "plant.csv", self.sc.n + 1)
            if armed is not None and not any(armed):
                landed = True
                break
            time.sleep(0.1)  # polling a log file the SITL appends to every tick
        self.stop_all()
        return landed
