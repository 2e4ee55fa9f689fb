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
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from swarm_common.cpus import usable_cpus
from swarm_common.stopping import STOP_DEADLINE_S
from swarm_ctl import config, fabric, fleet, hosts, ports, report, runs
from swarm_ctl.config import ConfigError, Scenario
from swarm_ctl.logio import read_csv

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def shifted(data: dict, offset: int) -> dict:
    """The scenario dict with every port of [swarm] moved by ``offset`` (parallel runs)."""
    if not offset:
        return data
    sw = dict(data.get("swarm", {}))
    defaults = config.SwarmConfig()
    for key in ("zenoh_base_port", "api_port_base", "sitl_port_base", "gcs_port"):
        sw[key] = int(sw.get(key, getattr(defaults, key))) + offset
    return {**data, "swarm": sw}


CLIMB_RATE_M_S = {"ardupilot": 2.5, "px4": 1.5}  # the SITL's default WPNAV_SPEED_UP, MPC_TKO_SPEED


def min_start_s(sc: Scenario) -> float:
    """Simulated time the setup needs before the common start: connect and arm (~2 s), climb to
    the altitude at the personality's takeoff rate, 1 s to settle in hover."""
    top = float(sc.altitudes().max())  # the highest formation layer climbs longest
    return 2.0 + top / CLIMB_RATE_M_S[sc.vehicle.personality] + 1.0


def setup_pace(sc: Scenario) -> float:
    """The lock-step SITL's pace during the setup (× real time): swarm.setup_speed_factor up to
    8 vehicles, then slower in proportion (16 vehicles: half), so that a large fleet setting up
    at once on few cores still hovers before the clock reaches swarm.start_s (where the start
    barrier holds it, freezing any vehicle still climbing). Measured here: 1 of 20 16-vehicle
    launches at load ~40 had an agent still climbing when the clock reached the start at 5x."""
    return sc.swarm.setup_speed_factor * min(1.0, 8.0 / (sc.n + 1))


# lock-step: how much longer than the neighbour wait the SITL waits for a vehicle's answer
# (wall s): the agent's own turn after its wait (the step, the send, a busy machine's delays)
LOCKSTEP_TURN_S = 1.0


def sitl_config(sc: Scenario, log_dir: Path, realtime: bool) -> dict:
    """The [sitl] table for this scenario: vehicle i = agent i (0 the windless leader)."""
    wind = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(sc.wind).items()}
    v = sc.vehicle
    limits = asdict(v.limits)
    vehicles = [{"pose": list(sc.leader_initial), "personality": v.personality,
                 "frame": v.frame, "wind": {"kind": "none"}, "limits": limits}]  # fmt: skip
    vehicles += [{"pose": list(p), "personality": v.personality, "frame": v.frame, "wind": wind,
                  "limits": limits} for p in sc.follower_initial]  # fmt: skip
    sw = sc.swarm
    # a swarm split over hosts: the SITL binds its host's address and vehicle i sends to the
    # host of agent i (all on 127.0.0.1 otherwise)
    here = hosts.sitl_address(sc)
    remote = [hosts.agent_address(sc, i) for i in range(sc.n + 1)]
    if len(set(remote)) > 1:
        for v, addr in zip(vehicles, remote, strict=True):
            v["api_remote_host"] = addr
    table = {
        "schema_version": 1,
        "dt_s": sc.dt_s,
        "clock": "realtime" if realtime else "lockstep",
        "speed_factor": 1.0 if realtime else setup_pace(sc),
        # a live agent answers once its neighbours' states are in (it waits for them up to
        # swarm.neighbour_wait_s) and its step is done: a tick given up on sooner makes a
        # neighbour's delay cost a live agent its own tick (docs/findings.md). A dead agent
        # costs 3 timed-out ticks, then its vehicle is no longer waited for (its failsafe
        # stops it)
        "lockstep_timeout_s": sw.neighbour_wait_s + LOCKSTEP_TURN_S,
        "lockstep_drop_after": 3,
        "wind_epoch": "first_setpoint",
        "log_dir": str(log_dir),
        "tlog_timestamps": "sim",
        "start_barrier_s": sw.start_s,
        # the barrier is a last resort: every agent gives up on its own set-up steps first
        # (swarm.setup_timeout_s each) and the launcher reports it; a barrier that timed out
        # before a slow agent (a busy machine) arrived would start the swarm without it
        "start_barrier_timeout_s": 2.0 * sw.setup_timeout_s + 1.0 * (sc.n + 1),
        "ports": {"host": here, "api_local_base": sw.sitl_port_base,
                  "api_remote_host": remote[0], "api_remote_base": sw.api_port_base,
                  "gcs": True, "gcs_local": 0, "gcs_remote_host": here,
                  "gcs_remote": sw.gcs_port},
        "vehicle": vehicles,
    }  # fmt: skip
    return {"sitl": table}


@dataclass
class Child:
    """One child process of the run."""

    name: str
    proc: subprocess.Popen
    log: Path


def _tail_row(path: Path) -> list[str] | None:
    """The last complete line of a CSV (cheap: reads the end of the file)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            lines = fh.read().decode(errors="replace").split("\n")
    except OSError:
        return None
    complete = [ln for ln in lines[:-1] if ln]
    if len(complete) < 1 or complete[-1].startswith("tick"):
        return None
    return complete[-1].split(",")


CPU_LOOK_S = 0.1  # the watch loop's looks at the children's CPU time during the flight


class CpuBudget:
    """CPU time each child process spends per tick of the flight (µs, user + system, all its
    threads, from /proc: Linux only), over the window between two of the watch loop's looks
    at the followers' logs: the first once the swarm has flown a tick, the last before any
    follower has flown its last (so no process is landing or gone yet).

    On a machine with C cores no run can be faster than C · T / (the total per tick): the
    ceiling a lock-step RTF is measured against (docs/scale.md)."""

    def __init__(self) -> None:
        self.first: tuple[int, dict[str, float]] | None = None
        self.last: tuple[int, dict[str, float]] | None = None
        self._hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

    def _read(self, pid: int) -> float | None:
        try:
            with open(f"/proc/{pid}/stat", "rb") as fh:
                fields = fh.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            return None
        return (int(fields[11]) + int(fields[12])) / self._hz  # utime + stime

    def sample(self, k: int, steps: int, children: list[Child]) -> None:
        """Look at every running child's CPU time now that the slowest follower is at tick k."""
        if k < 1 or k >= steps - 1:
            return
        cpu = {}
        for c in children:
            if c.proc.poll() is None:
                t = self._read(c.proc.pid)
                if t is not None:
                    cpu[c.name] = t
        if self.first is None:
            self.first = (k, cpu)
        else:
            self.last = (k, cpu)

    def per_tick(self, min_ticks: int = 100) -> dict | None:
        """{"ticks": window, "processes": {name: µs per tick}, "total_us": sum} or None (no
        window of ``min_ticks`` ticks, or no /proc)."""
        if self.first is None or self.last is None:
            return None
        (k0, c0), (k1, c1) = self.first, self.last
        if k1 - k0 < min_ticks:
            return None
        per = {n: round((c1[n] - c0[n]) / (k1 - k0) * 1e6, 1) for n in c1 if n in c0}
        if not per:
            return None
        return {"ticks": k1 - k0, "processes": per, "total_us": round(sum(per.values()), 1)}


class Launcher:
    """Starts, watches and stops the processes of one launched run."""

    def __init__(
        self,
        sc_path: Path,
        sc: Scenario,
        out: Path,
        realtime: bool,
        quiet: bool,
        restart_sitl: int = 0,
        share=None,
        agents_per_process: int = 1,
    ):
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
        self.children: list[Child] = []
        self.t0 = time.monotonic()
        self.interrupted = False  # set by the first Ctrl-C / SIGTERM
        self.t_sim = 0.0  # simulated time of the swarm's slowest follower (s since the start)
        self.cpu = CpuBudget()

    def spawn(self, name: str, cmd: list[str]) -> Child:
        log = self.out / "logs" / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 - owned by the child
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        # a process group of its own: a terminal's Ctrl-C reaches the launcher, which stops
        # the children in order (agents land first, the SITL flies on until they have)
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                preexec_fn=_die_with_parent, process_group=0)  # fmt: skip
        fh.close()
        child = Child(name, proc, log)
        self.children.append(child)
        return child

    def start_router(self, listen: str, timeout_s: float = 30.0) -> None:
        """Start the swarm's Zenoh router (``transports.router``) listening on ``listen``
        with ``RUN/router.json5`` (TLS + ACL with zenoh_tls) and wait for its ``up`` line."""
        from transports.router import write_router_config

        path = write_router_config(self.out / "router.json5", fabric.router_config(self.sc, listen))
        self.router = self.spawn("router", [sys.executable, "-m", "transports.router",
                                            "--config", str(path),
                                            "--watch-swarm", self.sc.swarm.swarm_id])  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.router.proc.poll() is None:
            if any(ln.startswith("router ") and ln.endswith(" up")
                   for ln in self.router.log.read_text(errors="replace").splitlines()):  # fmt: skip
                return
            time.sleep(0.02)  # polling the child's log for a condition, bounded by timeout_s
        txt = [ln for ln in self.router.log.read_text(errors="replace").splitlines() if ln]
        raise ConfigError(f"the Zenoh router on {listen} did not start: "
                          f"{txt[-1] if txt else 'no output'}")  # fmt: skip

    def start(self) -> None:
        # the router first (agents are its clients), then the agents: their imports take a
        # while, and the SITL's setup clock runs as soon as it starts (an agent's link simply
        # waits for the first HEARTBEAT)
        py = sys.executable
        if fabric.launches_router(self.sc, self.share):
            self.start_router(fabric.router_endpoint(self.sc))
        self.agents = []
        k = self.agents_per_process
        for g in range(0, len(self.agent_ids), k):
            ids = self.agent_ids[g : g + k]  # one process flies these agents (--id 1,2,3)
            cmd = [py, "-m", "swarm_ctl", "agent", str(self.sc_path),
                   "--id", ",".join(map(str, ids)), "--run-dir", str(self.out)]  # fmt: skip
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
        cmd = [sys.executable, "-m", "swarm_ctl", "view", "--run-dir", str(self.out),
               "--view-port", str(port)]  # fmt: skip
        child = self.spawn("view", cmd)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and child.proc.poll() is None:
            for ln in child.log.read_text(errors="replace").splitlines():
                if ln.startswith("view: http://"):
                    print(ln, flush=True)
                    return ln.removeprefix("view: ")
            time.sleep(0.05)  # polling the child's log for a condition, bounded by timeout_s
        txt = [ln for ln in child.log.read_text(errors="replace").splitlines() if ln.strip()]
        sys.stderr.write(f"launch: the view did not start: {txt[-1] if txt else 'no output'}\n")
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
        for c in self.children:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for c in self.children:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()

    def progress(self) -> str:
        """The status line: simulated time, real-time factor and the worst consensus error
        |e_i| (x, y) over the followers' last logged ticks; records ``t_sim``."""
        return self.status()[1]

    def status(self) -> tuple[int | None, str]:
        """(the slowest follower's tick k, or None while setting up; the status text)."""
        worst, k_min = 0.0, None
        for i in self.followers:
            row = _tail_row(self.out / f"agent{i}.csv")
            if row is None:
                return None, f"setting up ({time.monotonic() - self.t0:.0f} s)"
            k = int(row[1])
            k_min = k if k_min is None else min(k_min, k)
            try:
                e = math.hypot(float(row[15]), float(row[16]))
            except (ValueError, IndexError):
                e = math.nan
            worst = max(worst, e) if math.isfinite(e) else math.inf
        t_sim = (k_min or 0) * self.sc.dt_s
        self.t_sim = t_sim
        wall = time.monotonic() - self.t_run if hasattr(self, "t_run") else 0.0
        rtf = t_sim / wall if wall > 0 else 0.0
        return (
            k_min,
            f"t = {t_sim:.2f} / {self.sc.duration_s:g} s, RTF {rtf:.2f}x, worst |e_i| {worst:.3f} m",
        )

    def watch(self) -> list[str]:
        """Wait for the agents; returns the names of children that failed.

        A failure during setup stops the run at once. Once the run has started, an agent that
        dies is reported at once and the others fly on (the swarm is built to survive it);
        the SITL dying ends the run.
        """
        from tqdm import tqdm

        failed: list[str] = []
        last = last_cpu = 0.0
        bar = tqdm(total=self.sc.steps, desc=f"{self.sc.name}: setting up", unit="tick",
                   file=sys.stderr, disable=self.quiet, dynamic_ncols=True, leave=True,
                   bar_format="{desc} |{bar}| {percentage:3.0f}%")  # fmt: skip
        while not self.interrupted:
            states = [(c, c.proc.poll()) for c in self.agents]
            bad = [c for c, rc in states if rc not in (None, 0) and c.name not in failed]
            running = hasattr(self, "t_run")
            for c in bad:
                failed.append(c.name)
                rc = c.proc.returncode
                how = f"signal {-rc}" if rc < 0 else f"exit {rc}"
                sys.stderr.write(f"\nlaunch: {c.name} died ({how}) after "
                                 f"{time.monotonic() - self.t0:.1f} s"
                                 + ("; the swarm flies on\n" if running else "\n"))  # fmt: skip
                sys.stderr.flush()
            router = getattr(self, "router", None)
            if router is not None and router.proc.poll() is not None:
                sys.stderr.write(f"\nlaunch: the Zenoh router died (exit {router.proc.returncode})"
                                 "; the agents lost their neighbours\n")  # fmt: skip
                failed.append("router")
                break
            if self.runs_sitl and self.sitl.proc.poll() is not None:
                rc = self.sitl.proc.returncode
                if (
                    running
                    and self.sitl_restarts_left > 0
                    and not all(r is not None for _, r in states)
                ):
                    self.sitl_restarts_left -= 1
                    sys.stderr.write(f"\nlaunch: the SITL died (exit {rc}); restarting it: the "
                                     "agents reconnect\n")  # fmt: skip
                    failed.append("sitl")
                    # no start barrier after a crash: the agents come back one by one and each
                    # joins when its vehicle is up again (the run is no longer deterministic)
                    restart = self.out / "sitl.restart.toml"
                    doc = tomllib.loads((self.out / "sitl.toml").read_text())
                    doc["sitl"]["start_barrier_s"] = -1.0
                    restart.write_text(config.dump_toml(doc))
                    self.sitl = self.spawn(
                        "sitl.restart", [sys.executable, "-m", "sitl_sim", str(restart)]
                    )
                else:
                    failed.append("sitl")
                    break
            if bad and not running:
                break
            if all(rc is not None for _, rc in states):
                break
            now = time.monotonic()
            if not hasattr(self, "t_run") and (self.out / f"agent{self.followers[0]}.csv").exists():
                self.t_run = now
            redraw = now - last > 0.5 and not self.quiet
            # the CPU budget's window needs two looks inside the flight: a 5-s flight at 5x
            # real time lasts one second
            if redraw or (running and now - last_cpu > CPU_LOOK_S):
                k, text = self.status()
                if k is not None and running:
                    self.cpu.sample(k, self.sc.steps, self.children)
                    last_cpu = now
                if redraw:
                    if k is not None:
                        bar.n = min(k + 1, self.sc.steps)
                    bar.set_description_str(f"{self.sc.name}: {text}")  # redraws
                    last = now
            time.sleep(0.05)  # a watch loop over child processes, not a synchronisation
        bar.close()
        return failed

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
                row = _tail_row(self.out / "sitl" / "plant.csv")
                if row is not None and row[0].isdigit() and int(row[0]) >= last:
                    break
                time.sleep(0.05)  # polling the plant log the SITL appends to, bounded
            else:
                late.append("remote agents")
        router = getattr(self, "router", None)
        if router is not None:
            while time.monotonic() < deadline and router.proc.poll() is None:
                lines = [ln for ln in router.log.read_text(errors="replace").splitlines()
                         if ln.startswith("router: agents alive ")]  # fmt: skip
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
        self.progress()  # the simulated time reached, for the summary
        for c in self.agents:
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + agent_grace_s
        for c in self.agents:
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()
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


def check_view(sc: Scenario, port: int) -> None:
    """ConfigError if the view cannot serve this swarm on ``port``."""
    if not 0 <= port < 65536:
        raise ConfigError(f"--view-port = {port}: must be 0 (OS-chosen) .. 65535")
    if sc.swarm.zenoh_tls and sc.swarm.zenoh_tls_dir:  # else the launcher makes a PKI with it
        from swarm_ctl.fabric import viewer_tls

        viewer_tls(sc)  # the view's certificate: a ConfigError naming the missing file


def plant_armed(path: Path, n_vehicles: int) -> list[bool] | None:
    """The armed flag of every vehicle in the plant log's last complete tick (None: no tick)."""
    try:
        with open(path, "rb") as fh:
            header = fh.readline().decode().strip().split(",")
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 512 * (n_vehicles + 2)))
            lines = fh.read().decode(errors="replace").split("\n")[1:-1]
    except OSError:
        return None
    if "armed" not in header:
        return None
    rows = [ln.split(",") for ln in lines if ln and not ln.startswith("tick")]
    if len(rows) < n_vehicles:
        return None
    last = rows[-1][0]
    tick = [r for r in rows if r[0] == last]
    if len(tick) < n_vehicles:  # the last tick's rows are written together; take the one before
        prev = [r for r in rows if r[0] != last]
        if not prev:
            return None
        last = prev[-1][0]
        tick = [r for r in prev if r[0] == last]
    col = header.index("armed")
    return [r[col] not in ("0", "False", "false") for r in tick]


def merge(sc: Scenario, out: Path, interrupted: bool = False):
    """Plant log + agent logs -> a SimResult (one trial) in the reference's layout.

    An interrupted run is cut at the last tick every agent, the leader too, logged (what follows
    is the hold and the landing, and a follower's tick after its neighbour stopped used that
    neighbour's older state); None if no follower logged a tick. guard_count is the sum of the
    agents' guard column, loop_s the slowest agent's control-loop wall time."""
    from swarm_ctl.sim import SimResult

    # a restarted SITL logs to plant.1.csv, ...; the agents count the same lives as "epoch":
    # the merged run is the last life
    lives = sorted((out / "sitl").glob("plant*.csv"), key=lambda p: (len(p.name), p.name))
    pcols, plant = read_csv(lives[-1])
    pc = {c: i for i, c in enumerate(pcols)}
    logs = []
    for i in range(sc.n + 1):
        cols, a = read_csv(out / f"agent{i}.csv")
        if "epoch" in cols and len(a):
            a = a[a[:, cols.index("epoch")] == a[:, cols.index("epoch")].max()]
        logs.append(({c: j for j, c in enumerate(cols)}, a))
    n0 = round(sc.swarm.start_s / sc.dt_s)  # the common start tick (k = 0)
    steps = sc.steps
    if interrupted:
        last = [int(a[:, c["k"]].max()) if len(a) else -1 for c, a in logs]
        steps = min(steps, min(last) + 1)
        if steps <= 1:
            return None
    na, n = sc.n + 1, sc.n
    ticks = plant[:, pc["tick"]].astype(int)
    veh = plant[:, pc["vehicle"]].astype(int)
    pose = np.full((steps, 1, na, 3), np.nan)
    u = np.full((steps, 1, na, 2), np.nan)
    d = np.full((steps, 1, na, 2), np.nan)
    alt = np.full((steps, 1, na), np.nan)
    sel = (ticks >= n0) & (ticks < n0 + steps)
    k = ticks[sel] - n0
    vv = veh[sel]
    rows = plant[sel]
    pose[k, 0, vv] = rows[:, [pc["x_m"], pc["y_m"], pc["theta_rad"]]]
    u[k, 0, vv] = rows[:, [pc["v_cmd_m_s"], pc["w_cmd_rad_s"]]]
    d[k, 0, vv] = rows[:, [pc["d1_m_s"], pc["d2_rad_s"]]]
    alt[k, 0, vv] = rows[:, pc["alt_m"]]
    guard = np.zeros((1, n), dtype=int)
    for i, (c, a) in enumerate(logs[1:]):
        if "guard" in c and len(a):
            ks = a[:, c["k"]]
            guard[0, i] = int(np.nansum(a[(ks >= 0) & (ks < steps), c["guard"]]))
    loop = [json.loads(p.read_text()).get("loop_s") for p in out.glob("agent*.json")]
    loop_s = max((x for x in loop if isinstance(x, int | float) and math.isfinite(x)), default=0.0)

    def fol(names):
        # rows keyed by k (real time may skip ticks: those rows stay NaN)
        arr = np.full((steps, n, len(names)), np.nan)
        for i, (c, a) in enumerate(logs[1:]):
            ks = a[:, c["k"]].astype(int)
            ok = (ks >= 0) & (ks < steps)
            arr[ks[ok], i] = a[ok][:, [c[x] for x in names]]
        return arr[:, None]  # (S, 1, n, len(names))

    from swarm_ctl.report import checkpoint_weights

    w_c, w_a = checkpoint_weights(out, n)
    res = SimResult(
        scenario=sc,
        t_s=np.arange(steps) * sc.dt_s,
        pose=pose,
        u=u,
        d=d,
        x_hat=fol(["x_hat", "y_hat", "theta_hat"]),
        d_hat=fol(["d1_hat", "d2_hat"]),
        e=fol(["e_x", "e_y", "e_theta"]),
        u_nom=fol(["v_nom", "w_nom"]),
        j_hat=fol(["J_hat"])[..., 0],
        wc_norm=fol(["wc_norm"])[..., 0],
        wa_norm=fol(["wa_norm"])[..., 0],
        diverged_step=np.array([-1]),
        loop_s=loop_s,
        final_w_c=w_c[None],  # the agents' last weight checkpoints (NaN: none)
        final_w_a=w_a[None],
        guard_count=guard,
        alt_m=alt,
    )
    bad = ~np.isfinite(pose).all(axis=(1, 2, 3))
    if bad.any():
        res.diverged_step = np.array([int(np.argmax(bad))])
    return res


STALE = ("agent*.csv", "agent*.json", "agent*.weights.npz", "agent*.part*", "agent*.ready",
         "logs/*.log",
         "sitl/*", "*.png", "trajectory.csv", "metrics.json", "processes.json", "scenario.toml",
         "sitl.toml", "sitl.restart.toml", "pki/*", "router.json5")  # fmt: skip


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
    return src, shifted(config.merge(data, over), port_offset + ports.instance_offset(instance))


def per_process(value: int | str, sc: Scenario, share=None) -> int:
    """Agents per process from ``--agents-per-process``: K >= 1, or "auto": this host's agents
    spread evenly over one process per CPU this process may use but one (the SITL's and the
    router's; ``swarm_common.cpus.usable_cpus``: affinity and cgroup quota, not the host's
    count): all in one process on two CPUs, where that measured fastest (docs/scale.md)."""
    if str(value).strip() == "auto":
        agents = sc.n + 1 if share is None else len(share.agents)
        return max(1, -(-agents // max(1, usable_cpus() - 1)))
    try:
        k = int(value)
    except ValueError:
        k = 0
    if k < 1:
        raise ConfigError(f"--agents-per-process = {value}: must be an integer >= 1 or auto")
    return k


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
    one batch from four on, docs/scale.md); 1, one process per agent, is the default shape;
    "auto": one process per CPU the launcher may use but one (swarm_common.cpus; on two CPUs
    one process for all agents).
    """
    src, data = scenario_data(cfg, duration_s=duration_s, personality=personality,
                              overrides=overrides, port_offset=port_offset, instance=instance,
                              count=count, topology=topology, seed=seed,
                              formation=formation)  # fmt: skip
    sc = config.parse(data, str(src))  # validate before anything starts
    config.check_ports(sc)
    share = hosts.share_of(sc, host)
    agents_per_process = per_process(agents_per_process, sc, share)
    if share is not None and sc.swarm.zenoh_tls and not sc.swarm.zenoh_tls_dir:
        raise ConfigError(
            f"{src}: swarm.zenoh_tls = true with [[hosts]]: every host needs the same CA: set "
            "swarm.zenoh_tls_dir (python -m transports.zenoh_security DIR --swarm-id ID "
            "--agents N --router-host ADDR makes one; copy it to every host)"
        )
    if view_port is not None:
        check_view(sc, view_port)
    need = min_start_s(sc)
    if sc.swarm.start_s < need:
        raise ConfigError(
            f"{src}: swarm.start_s = {sc.swarm.start_s}: must be >= {need:.1f} s for a "
            f"{sc.vehicle.personality} climb to vehicle.altitude_m = {sc.altitudes().max():g} m "
            "(every vehicle must hover before the common start)"
        )
    port_lock = ports.PortLock(sc, instance, share).acquire()  # two launches never share a port
    try:
        ports.check_free(sc, instance, share)
        out, lock = runs.open_run_dir(out, sc.name)
    except BaseException:
        port_lock.release()
        raise
    try:
        return _launch_in(out, src, data, sc, realtime, quiet, restart_sitl, figures, view_port,
                          share, agents_per_process)  # fmt: skip
    finally:
        lock.release()
        port_lock.release()


def _launch_in(
    out, src, data, sc, realtime, quiet, restart_sitl, figures, view_port=None, share=None,
    agents_per_process=1,
) -> dict:  # fmt: skip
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
    sc_path = out / "scenario.toml"
    sc_path.write_text(f"# resolved from {src}\n" + config.dump_toml(data))
    sitl_doc = sitl_config(sc, out / "sitl", realtime)
    if sc.swarm.signing_secret_file:
        from swarm_common import keys

        try:
            secret = keys.load_secret(sc.swarm.signing_secret_file)
        except (keys.SigningKeyError, OSError) as exc:
            raise ConfigError(f"swarm.signing_secret_file: {exc}") from None
        sitl_doc["sitl"]["signing_key"] = keys.gcs_key(secret).hex()
        for i, v in enumerate(sitl_doc["sitl"]["vehicle"]):
            v["signing_key"] = keys.vehicle_key(secret, i + 1).hex()
    if share is None or share.sitl:  # only where the SITL runs (it may hold signing keys)
        sitl_path = out / "sitl.toml"
        sitl_path.touch(mode=0o600)
        os.chmod(sitl_path, 0o600)
        sitl_path.write_text(config.dump_toml(sitl_doc))

    runner = Launcher(sc_path, sc, out, realtime, quiet, restart_sitl, share, agents_per_process)
    signals = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.getsignal(s) for s in signals}

    class Abort(KeyboardInterrupt):
        """The second Ctrl-C / SIGTERM: stop everything at once (a KeyboardInterrupt, so that
        one arriving while the processes are being stopped still ends with status 130)."""

    def on_signal(signum, frame):
        if runner.interrupted:
            raise Abort
        runner.interrupted = True
        if not quiet:
            sys.stderr.write("\nlaunch: interrupted: the agents land their vehicles "
                             "(Ctrl-C again to stop at once)\n")  # fmt: skip

    for s in signals:  # installed even where SIGINT was ignored (a backgrounded launcher)
        signal.signal(s, on_signal)
    t0 = time.monotonic()
    failed: list[str] = []
    landed = None
    try:
        try:
            if view_port is not None:
                runner.start_view(view_port)
            runner.start()
            if not quiet and share is not None:
                print(f"launched host {share.name}: agents {list(share.agents)}"
                      + (", the SITL" if share.sitl else "") + (", the router" if share.router
                      else "") + f"; run folder {out}", file=sys.stderr)  # fmt: skip
            elif not quiet:
                procs = (f" in {len(runner.agents)} processes" if agents_per_process > 1
                         else "")  # fmt: skip
                print(f"launched SITL + {sc.n + 1} agents{procs} "
                      f"({'real time' if realtime else 'lock-step'}, {sc.vehicle.personality}); "
                      f"run folder {out}", file=sys.stderr)  # fmt: skip
            failed = runner.watch() if runner.started else []
            if runner.started and not failed and not runner.interrupted:
                failed += runner.wait_remote()  # the other hosts' agents still fly
            if runner.interrupted and runner.started:
                # flying or still setting up: the agents land, the SITL flies on until they have
                landed = runner.land_and_stop()
        except Abort:
            runner.stop_all(grace_s=1.0)
            report.write_json({"failed": ["interrupted"], "aborted": True, "out": str(out)},
                              out / "metrics.json")  # fmt: skip
            return {"failed": ["interrupted"], "aborted": True, "out": str(out),
                    "interrupted_at_s": runner.t_sim, "exit_codes": {}}  # fmt: skip
        finally:
            runner.stop_all()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - t0
    status = {c.name: c.proc.returncode for c in runner.children}
    result: dict = {"failed": failed, "exit_codes": status, "wall_s": wall, "out": str(out)}
    if runner.interrupted:
        result["interrupted_at_s"] = runner.t_sim
        result["landed"] = landed
    # which processes ended abnormally, written whatever happens next
    report.write_json({"exit_codes": status, "abnormal": sorted(set(failed)),
                       "interrupted": runner.interrupted}, out / "processes.json")  # fmt: skip
    agents = {}
    for i in runner.agent_ids:
        p = out / f"agent{i}.json"
        if p.exists():
            agents[str(i)] = json.loads(p.read_text())
    result["agents"] = agents
    budget = runner.cpu.per_tick()
    if budget is not None:
        result["cpu_per_tick"] = budget
    result.update(attack_counters(out, agents))
    if not realtime:
        result.update(lockstep_counters(out, agents))
    ran = (out / "sitl" / "plant.csv").exists() and all(
        (out / f"agent{i}.csv").exists() for i in range(sc.n + 1)
    )
    sitl_lost = "sitl" in failed and runner.sitl.proc.returncode != 0
    if share is not None:
        result["host"] = share.name  # a host's share: swarm-ctl merge-hosts merges the folders
    if ran and not sitl_lost:
        res = merge(sc, out, interrupted=runner.interrupted)
        if res is not None:
            report.write_trajectory_csv(report.trajectory_table(res), out / "trajectory.csv")
            m = report.run_metrics(res)
            m.update(result)
            m["realtime"] = realtime
            m["sim_s"] = res.t_s.size * sc.dt_s
            if runner.interrupted:
                m["interrupted_at_s"] = m["sim_s"]  # the last tick every agent flew
            m["loop_wall_s"] = (
                max((a.get("loop_s") or 0) for a in agents.values()) if agents else 0.0
            )
            if m["loop_wall_s"]:
                m["real_time_factor"] = m["sim_s"] / m["loop_wall_s"]
            m["figures"] = [p.name for p in report.run_figures(res, out)] if figures else []
            report.write_json(m, out / "metrics.json")
            return m
    report.write_json(result, out / "metrics.json")
    return result


def merge_hosts(out: Path, dirs: list[Path], figures: bool = True) -> dict:
    """Merge the run folders of a swarm launched over several hosts (``launch --host``, one
    folder per host, copied to one machine) into ``out``: trajectory.csv, metrics.json and the
    figures, as a one-host launch writes them (``hosts.merge_runs`` + ``merge``)."""
    hosts.merge_runs(out, dirs)
    sc = config.load(out / "scenario.toml")
    missing = [i for i in range(sc.n + 1) if not (out / f"agent{i}.csv").exists()]
    if missing:
        raise ConfigError(f"merge-hosts: no log of agents {missing} in {[str(d) for d in dirs]}")
    agents = {}
    for i in range(sc.n + 1):
        p = out / f"agent{i}.json"
        if p.exists():
            agents[str(i)] = json.loads(p.read_text())
    res = merge(sc, out)
    if res is None:
        raise ConfigError(f"merge-hosts: the logs in {out} hold no common tick")
    report.write_trajectory_csv(report.trajectory_table(res), out / "trajectory.csv")
    m = report.run_metrics(res)
    m.update({"failed": [], "exit_codes": {}, "out": str(out), "agents": agents,
              "hosts": [str(d) for d in dirs], "sim_s": res.t_s.size * sc.dt_s})  # fmt: skip
    m.update(attack_counters(out, agents))
    m["loop_wall_s"] = max((a.get("loop_s") or 0) for a in agents.values()) if agents else 0.0
    if m["loop_wall_s"]:
        m["real_time_factor"] = m["sim_s"] / m["loop_wall_s"]
    m["wall_s"] = m["loop_wall_s"]
    m["figures"] = [p.name for p in report.run_figures(res, out)] if figures else []
    report.write_json(m, out / "metrics.json")
    return m


SITL_REJECTS = ("unsigned", "bad_signature", "bad_crc", "malformed", "unknown_id", "truncated",
                "wrong_target")  # fmt: skip
AGENT_REJECTS = ("bad_signature", "bad_data", "foreign_datagrams", "wrong_system", "unknown_id",
                 "truncated", "nonfinite_telemetry")  # fmt: skip


def sitl_stats(out: Path) -> dict | None:
    """The SITL's counters from the last ``sitl-sim: stopped {...}`` line of its log."""
    for name in ("sitl.restart.log", "sitl.log"):
        log = out / "logs" / name
        if not log.exists():
            continue
        for line in reversed(log.read_text(errors="replace").splitlines()):
            if line.startswith("sitl-sim: stopped "):
                with contextlib.suppress(ValueError):
                    return json.loads(line[len("sitl-sim: stopped ") :])
    return None


def attack_counters(out: Path, agents: dict) -> dict:
    """What was refused: MAVLink frames rejected by the SITL's vehicles (unsigned, wrong key,
    foreign target...) and by the agents' links, and neighbour states dropped by reason."""
    by_sitl: dict[str, int] = {}
    st = sitl_stats(out)
    if st is not None:
        counters = [*st.get("vehicles", []), st.get("fleet", {})]
        for c in counters:
            for k, v in c.items():
                key = k.removeprefix("gcs_rx_").removeprefix("rx_")
                if key in SITL_REJECTS and (k.startswith("rx_") or k.startswith("gcs_rx_")):
                    by_sitl[key] = by_sitl.get(key, 0) + int(v)
    by_agents: dict[str, int] = {}
    drops: dict[str, int] = {}
    for a in agents.values():
        for k, v in (a.get("link") or {}).items():
            if k in AGENT_REJECTS:
                by_agents[k] = by_agents.get(k, 0) + int(v)
        for k, v in ((a.get("transport") or {}).get("dropped") or {}).items():
            drops[k] = drops.get(k, 0) + int(v)
    return {
        "rejected_mavlink": {"by_sitl": by_sitl, "by_agents": by_agents,
                             "sitl_counted": st is not None},
        "neighbour_drops": drops,
    }  # fmt: skip


def lockstep_counters(out: Path, agents: dict) -> dict:
    """Whether a lock-step launch flew the deterministic run (the one ``simulate
    --wire-float32`` computes): ticks the SITL integrated after its timeout without some
    vehicle's setpoint (``tick_timeouts``; at the start barrier ``barrier_timeouts``), vehicles
    it stopped waiting for, the followers' ticks flown without every in-neighbour's state of
    that tick, and ticks the agents missed. All zero: ``deterministic``. A loaded machine, a
    killed agent or a stall can each break it; the run is still a valid flight, only not the
    reference's."""
    st = sitl_stats(out) or {}
    fleet, vehicles = st.get("fleet") or {}, st.get("vehicles") or []
    c = {
        "tick_timeouts": int(fleet.get("lockstep_timeouts", 0)),
        "barrier_timeouts": int(fleet.get("barrier_timeouts", 0)),
        "vehicles_dropped": sum(1 for v in vehicles if v.get("lockstep_dropped")),
        "missing_neighbour_ticks": sum(int(a.get("missing_neighbour_ticks") or 0)
                                       for k, a in agents.items() if int(k) > 0),
        "missed_ticks": sum(int(a.get("missed_ticks") or 0) for a in agents.values()),
        "sitl_counted": bool(st),
    }  # fmt: skip
    c["deterministic"] = bool(st) and not any(
        c[k] for k in ("tick_timeouts", "barrier_timeouts", "vehicles_dropped",
                       "missing_neighbour_ticks", "missed_ticks")
    )  # fmt: skip
    return {"lockstep": c}


def describe_failure(result: dict, out: Path) -> str:
    """One line per failed process with the last line of its log."""
    lines = []
    for name in result["failed"]:
        log = out / "logs" / f"{name}.log"
        tail = ""
        if log.exists():
            txt = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
            tail = txt[-1] if txt else ""
        code = result["exit_codes"].get(name)
        lines.append(f"  {name} (exit {code}): {tail}")
    return "\n".join(lines)


__all__ = ["ConfigError", "describe_failure", "launch", "merge", "merge_hosts", "sitl_config"]
