"""``swarm-ctl launch``: the SITL and one process per agent on loopback, one run directory.

The launcher writes the resolved scenario (``scenario.toml``) and the SITL's configuration
(``sitl.toml``) into the run directory, starts ``python -m sitl_sim`` and ``swarm-ctl agent``
for agents 0..n, shows progress (simulated time, real-time factor, worst consensus error),
and at the end merges the SITL's plant log and the agents' logs into ``trajectory.csv`` (the
reference simulation's format), ``metrics.json`` and the figures. Every child dies with the
launcher (SIGTERM on Ctrl-C or SIGTERM, and the kernel's parent-death signal if the launcher
itself is killed), so no process is left behind.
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

from swarm_ctl import config, report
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
    return 2.0 + sc.vehicle.altitude_m / CLIMB_RATE_M_S[sc.vehicle.personality] + 1.0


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
    table = {
        "schema_version": 1,
        "dt_s": sc.dt_s,
        "clock": "realtime" if realtime else "lockstep",
        "speed_factor": 1.0 if realtime else sw.setup_speed_factor,
        # a dead agent costs 3 timed-out ticks, then its vehicle is no longer waited for (its
        # failsafe stops it); a live agent answers within milliseconds
        "lockstep_timeout_s": 1.0,
        "lockstep_drop_after": 3,
        "wind_epoch": "first_setpoint",
        "log_dir": str(log_dir),
        "tlog_timestamps": "sim",
        "start_barrier_s": sw.start_s,
        "ports": {"host": "127.0.0.1", "api_local_base": sw.sitl_port_base,
                  "api_remote_host": "127.0.0.1", "api_remote_base": sw.api_port_base,
                  "gcs": True, "gcs_local": 0, "gcs_remote_host": "127.0.0.1",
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
    ):
        self.sc_path, self.sc, self.out = sc_path, sc, out
        self.realtime, self.quiet = realtime, quiet
        self.sitl_restarts_left = restart_sitl
        self.children: list[Child] = []
        self.t0 = time.monotonic()

    def spawn(self, name: str, cmd: list[str]) -> Child:
        log = self.out / "logs" / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 - owned by the child
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                preexec_fn=_die_with_parent)  # fmt: skip
        fh.close()
        child = Child(name, proc, log)
        self.children.append(child)
        return child

    def start(self) -> None:
        # agents first: their imports take a while, and the SITL's setup clock runs as soon as
        # it starts (an agent's link simply waits for the first HEARTBEAT)
        py = sys.executable
        self.agents = []
        for i in range(self.sc.n + 1):
            cmd = [py, "-m", "swarm_ctl", "agent", str(self.sc_path), "--id", str(i),
                   "--run-dir", str(self.out)]  # fmt: skip
            if self.realtime:
                cmd.append("--realtime")
            self.agents.append(self.spawn(f"agent{i}", cmd))
        self.wait_agents_ready()
        self.sitl = self.spawn("sitl", [py, "-m", "sitl_sim", str(self.out / "sitl.toml")])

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
        deadline = time.monotonic() + self.sc.swarm.setup_timeout_s + 1.0 * len(self.agents)
        waiting = list(range(len(self.agents)))
        while waiting and time.monotonic() < deadline:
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
        worst, k_min = 0.0, None
        for i in range(1, self.sc.n + 1):
            row = _tail_row(self.out / f"agent{i}.csv")
            if row is None:
                return f"setting up ({time.monotonic() - self.t0:.0f} s)"
            k = int(row[1])
            k_min = k if k_min is None else min(k_min, k)
            try:
                e = math.hypot(float(row[15]), float(row[16]))
            except (ValueError, IndexError):
                e = math.nan
            worst = max(worst, e) if math.isfinite(e) else math.inf
        t_sim = (k_min or 0) * self.sc.dt_s
        wall = time.monotonic() - self.t_run if hasattr(self, "t_run") else 0.0
        rtf = t_sim / wall if wall > 0 else 0.0
        return f"t = {t_sim:6.2f} / {self.sc.duration_s:g} s  RTF {rtf:5.2f}x  worst |e_xy| {worst:.3f} m"

    def watch(self) -> list[str]:
        """Wait for the agents; returns the names of children that failed.

        A failure during setup stops the run at once. Once the run has started, an agent that
        dies is reported at once and the others fly on (the swarm is built to survive it);
        the SITL dying ends the run.
        """
        failed: list[str] = []
        last = 0.0
        while True:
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
            if self.sitl.proc.poll() is not None:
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
            if not hasattr(self, "t_run") and (self.out / "agent1.csv").exists():
                self.t_run = now
            if not self.quiet and now - last > 0.5:
                sys.stderr.write("\r" + self.progress().ljust(78))
                sys.stderr.flush()
                last = now
            time.sleep(0.05)  # a watch loop over child processes, not a synchronisation
        if not self.quiet:
            sys.stderr.write("\n")
        return failed


def check_view(sc: Scenario, port: int) -> None:
    """ConfigError if the view cannot serve this swarm on ``port``."""
    if not 0 <= port < 65536:
        raise ConfigError(f"--view-port = {port}: must be 0 (OS-chosen) .. 65535")
    if sc.swarm.zenoh_tls:
        raise ConfigError(
            "--view with swarm.zenoh_tls = true: not supported (the swarm's ACL admits agents "
            "only); attach with swarm-ctl view --zenoh-config instead"
        )


def merge(sc: Scenario, out: Path):
    """Plant log + agent logs -> a SimResult (one trial) in the reference's layout."""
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
    na, n = sc.n + 1, sc.n
    ticks = plant[:, pc["tick"]].astype(int)
    veh = plant[:, pc["vehicle"]].astype(int)
    pose = np.full((steps, 1, na, 3), np.nan)
    u = np.full((steps, 1, na, 2), np.nan)
    d = np.full((steps, 1, na, 2), np.nan)
    sel = (ticks >= n0) & (ticks < n0 + steps)
    k = ticks[sel] - n0
    vv = veh[sel]
    rows = plant[sel]
    pose[k, 0, vv] = rows[:, [pc["x_m"], pc["y_m"], pc["theta_rad"]]]
    u[k, 0, vv] = rows[:, [pc["v_cmd_m_s"], pc["w_cmd_rad_s"]]]
    d[k, 0, vv] = rows[:, [pc["d1_m_s"], pc["d2_rad_s"]]]

    def fol(names):
        # rows keyed by k (real time may skip ticks: those rows stay NaN)
        arr = np.full((steps, n, len(names)), np.nan)
        for i, (c, a) in enumerate(logs[1:]):
            ks = a[:, c["k"]].astype(int)
            ok = (ks >= 0) & (ks < steps)
            arr[ks[ok], i] = a[ok][:, [c[x] for x in names]]
        return arr[:, None]  # (S, 1, n, len(names))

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
        loop_s=math.nan,
        final_w_c=np.zeros((1, n, 6)),
        final_w_a=np.zeros((1, n, 3, 2)),
    )
    bad = ~np.isfinite(pose).all(axis=(1, 2, 3))
    if bad.any():
        res.diverged_step = np.array([int(np.argmax(bad))])
    return res


def launch(
    cfg: str | Path | None = None,
    out: Path = Path("runs/launch"),
    *,
    realtime: bool = False,
    duration_s: float | None = None,
    port_offset: int = 0,
    personality: str | None = None,
    overrides: dict | None = None,
    figures: bool = True,
    quiet: bool = False,
    restart_sitl: int = 0,
    view_port: int | None = None,
) -> dict:
    """Run the swarm; returns the run's metrics (with ``failed`` listing failed processes).

    ``view_port`` (not None): also serve the live web view on 127.0.0.1 (0: an OS-chosen port)
    and print ``view: <url>`` before the agents start (``swarm_ctl.view``)."""
    src = config.resolve(cfg)
    with open(src, "rb") as fh:
        data = tomllib.load(fh)
    over = dict(overrides or {})
    if duration_s is not None:
        over = config.merge(over, {"timing": {"duration_s": duration_s}})
    if personality is not None:
        over = config.merge(over, {"vehicle": {"personality": personality}})
    data = shifted(config.merge(data, over), port_offset)
    sc = config.parse(data, str(src))  # validate before anything starts
    config.check_ports(sc)
    if view_port is not None:
        check_view(sc, view_port)
    need = min_start_s(sc)
    if sc.swarm.start_s < need:
        raise ConfigError(
            f"{src}: swarm.start_s = {sc.swarm.start_s}: must be >= {need:.1f} s for a "
            f"{sc.vehicle.personality} climb to vehicle.altitude_m = {sc.vehicle.altitude_m} m "
            "(every vehicle must hover before the common start)"
        )
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    # a new run in an old directory: nothing of the previous run may be mistaken for this one's
    # (a weight checkpoint would be restored by --rejoin, an old plant log merged)
    stale = [*out.glob("agent*.csv"), *out.glob("agent*.json"), *out.glob("agent*.weights.npz")]
    stale += [*out.glob("agent*.ready")]
    stale += [*(out / "sitl").glob("plant*.csv"), *(out / "sitl").glob("vehicle*.tlog")]
    stale += [out / "processes.json", out / "metrics.json", out / "sitl.restart.toml"]
    for path in stale:
        path.unlink(missing_ok=True)
    if sc.swarm.zenoh_tls and not sc.swarm.zenoh_tls_dir:
        from transports.zenoh_security import make_local_pki

        try:
            make_local_pki(out / "pki", sc.swarm.swarm_id, range(sc.n + 1))
        except (RuntimeError, OSError) as exc:
            raise ConfigError(f"swarm.zenoh_tls = true: cannot make certificates: {exc}") from None
        data = config.merge(data, {"swarm": {"zenoh_tls_dir": str(out / "pki")}})
        sc = config.parse(data, str(src))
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
    sitl_path = out / "sitl.toml"
    sitl_path.touch(mode=0o600)
    os.chmod(sitl_path, 0o600)  # it may hold signing keys
    sitl_path.write_text(config.dump_toml(sitl_doc))

    runner = Launcher(sc_path, sc, out, realtime, quiet, restart_sitl)
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_signal)
    t0 = time.monotonic()
    failed: list[str] = []
    try:
        if view_port is not None:
            runner.start_view(view_port)
        runner.start()
        if not quiet:
            print(f"launched SITL + {sc.n + 1} agents ({'real time' if realtime else 'lock-step'}"
                  f", {sc.vehicle.personality}); logs in {out}/logs", file=sys.stderr)  # fmt: skip
        failed = runner.watch()
    except KeyboardInterrupt:
        failed = ["interrupted"]
    finally:
        runner.stop_all()
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - t0
    status = {c.name: c.proc.returncode for c in runner.children}
    result: dict = {"failed": failed, "exit_codes": status, "wall_s": wall}
    # which processes ended abnormally, written whatever happens next
    report.write_json({"exit_codes": status, "abnormal": sorted(set(failed))},
                      out / "processes.json")  # fmt: skip
    agents = {}
    for i in range(sc.n + 1):
        p = out / f"agent{i}.json"
        if p.exists():
            agents[str(i)] = json.loads(p.read_text())
    result["agents"] = agents
    ran = (out / "sitl" / "plant.csv").exists() and all(
        (out / f"agent{i}.csv").exists() for i in range(sc.n + 1)
    )
    sitl_lost = "sitl" in failed and runner.sitl.proc.returncode != 0
    if ran and not sitl_lost and "interrupted" not in failed:
        res = merge(sc, out)
        report.write_trajectory_csv(report.trajectory_table(res), out / "trajectory.csv")
        m = report.run_metrics(res)
        m.update(result)
        m["realtime"] = realtime
        m["sim_s"] = res.t_s.size * sc.dt_s
        m["loop_wall_s"] = max((a.get("loop_s") or 0) for a in agents.values()) if agents else None
        if m["loop_wall_s"]:
            m["real_time_factor"] = m["sim_s"] / m["loop_wall_s"]
        report.write_json(m, out / "metrics.json")
        if figures:
            report.run_figures(res, out)
        return m
    report.write_json(result, out / "metrics.json")
    return result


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


__all__ = ["ConfigError", "describe_failure", "launch", "merge", "sitl_config"]
