"""The launch's watch loop: the progress line (simulated time, RTF, worst consensus error),
the CPU budget's looks, and what to do when a child dies."""

from __future__ import annotations

import math
import sys
import time
from typing import TYPE_CHECKING

from swarm_ctl.launch.children import tail_row
from swarm_ctl.launch.cpu import CPU_LOOK_S

if TYPE_CHECKING:
    from swarm_ctl.launch.supervisor import Launcher


def status(r: Launcher) -> tuple[int | None, str]:
    """(the slowest follower's tick k, or None while setting up; the status line: simulated
    time, real-time factor and the worst consensus error |e_i| (x, y) over the followers' last
    logged ticks); records ``r.t_sim``."""
    worst, k_min = 0.0, None
    for i in r.followers:
        row = tail_row(r.out / f"agent{i}.csv")
        if row is None:
            return None, f"setting up ({time.monotonic() - r.t0:.0f} s)"
        k = int(row[1])
        k_min = k if k_min is None else min(k_min, k)
        try:
            e = math.hypot(float(row[15]), float(row[16]))
        except (ValueError, IndexError):
            e = math.nan
        worst = max(worst, e) if math.isfinite(e) else math.inf
    t_sim = (k_min or 0) * r.sc.dt_s
    r.t_sim = t_sim
    wall = time.monotonic() - r.t_run if hasattr(r, "t_run") else 0.0
    rtf = t_sim / wall if wall > 0 else 0.0
    return (
        k_min,
        f"t = {t_sim:.2f} / {r.sc.duration_s:g} s, RTF {rtf:.2f}x, worst |e_i| {worst:.3f} m",
    )


def watch(r: Launcher) -> list[str]:
    """Wait for the agents; returns the names of children that failed.

    A failure during setup stops the run at once. Once the run has started, an agent that
    dies is reported at once and the others fly on (the swarm is built to survive it);
    the SITL dying ends the run.
    """
    from tqdm import tqdm

    failed: list[str] = []
    last = last_cpu = 0.0
    bar = tqdm(
        total=r.sc.steps,
        desc=f"{r.sc.name}: setting up",
        unit="tick",
        file=sys.stderr,
        disable=r.quiet,
        dynamic_ncols=True,
        leave=True,
        bar_format="{desc} |{bar}| {percentage:3.0f}%",
    )
    while not r.interrupted:
        states = [(c, c.proc.poll()) for c in r.agents]
        bad = [c for c, rc in states if rc not in (None, 0) and c.name not in failed]
        running = hasattr(r, "t_run")
        for c in bad:
            failed.append(c.name)
            rc = c.proc.returncode
            how = f"signal {-rc}" if rc < 0 else f"exit {rc}"
            sys.stderr.write(
                f"\nlaunch: {c.name} died ({how}) after "
                f"{time.monotonic() - r.t0:.1f} s" + ("; the swarm flies on\n" if running else "\n")
            )
            sys.stderr.flush()
        router = getattr(r, "router", None)
        if router is not None and router.proc.poll() is not None:
            sys.stderr.write(
                f"\nlaunch: the Zenoh router died (exit {router.proc.returncode})"
                "; the agents lost their neighbours\n"
            )
            failed.append("router")
            break
        if r.runs_sitl and r.sitl.proc.poll() is not None:
            rc = r.sitl.proc.returncode
            if running and r.sitl_restarts_left > 0 and not all(r is not None for _, r in states):
                failed.append("sitl")
                r.restart_sitl(rc)
            else:
                failed.append("sitl")
                break
        if bad and not running:
            break
        if all(rc is not None for _, rc in states):
            break
        now = time.monotonic()
        if not hasattr(r, "t_run") and (r.out / f"agent{r.followers[0]}.csv").exists():
            r.t_run = now
        redraw = now - last > 0.5 and not r.quiet
        # the CPU budget's window needs two looks inside the flight: a 5-s flight at 5x
        # real time lasts one second
        if redraw or (running and now - last_cpu > CPU_LOOK_S):
            k, text = status(r)
            if k is not None and running:
                r.cpu.sample(k, r.sc.steps, r.children)
                last_cpu = now
            if redraw:
                if k is not None:
                    bar.n = min(k + 1, r.sc.steps)
                bar.set_description_str(f"{r.sc.name}: {text}")  # redraws
                last = now
        time.sleep(0.05)  # a watch loop over child processes, not a synchronisation
    bar.close()
    return failed
