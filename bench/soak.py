"""Endurance: a launched swarm flown in real time for minutes, watched per minute.

Starts ``swarm-ctl launch --count N --topology random --realtime`` (the separation layer on, as
for every ``--count`` swarm) as a real process tree and, every ``--sample`` seconds of wall
time, reads each of its processes' resident memory and open file descriptors from /proc and
the bytes the run folder holds. After the flight it reads the agents' logs for the ticks each
follower missed (a real-time agent that falls behind skips SITL ticks: gaps in its log's
``k``). Per minute of flight it prints: missed ticks (% of follower ticks of that simulated
minute), RSS (MiB) and open files of every process (the launcher, the SITL, the router if any,
each agent process) at the minute's last sample, and the log bytes written in the minute; then
each process's RSS growth from the end of the first minute to the end (%), and its fd change.

    python bench/soak.py [--minutes 3] [--count 16] [--instance 7] [--sample 5] [--safety R]
                         [--out DIR] [--json soak.json]

What it reads is Linux's /proc. Figures depend on the machine's load: print ``uptime`` beside
them. A 30-minute soak is ``--minutes 30``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swarm_ctl import config
from swarm_ctl.logio import read_csv


def _children(root: int) -> dict[int, str]:
    """{pid: short name} of ``root`` and every process under it."""
    parent: dict[int, int] = {}
    names: dict[int, str] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        pid = int(d.name)
        parent[pid] = int(stat.rsplit(")", 1)[1].split()[1])
        names[pid] = _name(cmd)
    out = {}
    for pid in names:
        p = pid
        while p > 1 and p != root:
            p = parent.get(p, 1)
        if p == root:
            out[pid] = names[pid]
    return out


def _name(cmd: str) -> str:
    if " launch " in cmd:
        return "launcher"
    if "sitl_sim" in cmd:
        return "sitl"
    if " agent " in cmd and "--id" in cmd:
        return "agents " + cmd.split("--id", 1)[1].split()[0]
    if "router" in cmd:
        return "router"
    return cmd.split(" ")[0].rsplit("/", 1)[-1][:20]


def _sample(pid: int) -> tuple[float, int] | None:
    """(RSS MiB, open fds) of ``pid``, None if it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text().splitlines()
        rss = next(int(line.split()[1]) for line in status if line.startswith("VmRSS"))
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, StopIteration):
        return None
    return rss / 1024.0, fds


def _bytes(run: Path) -> int:
    return sum(p.stat().st_size for p in run.rglob("*") if p.is_file())


def missed_per_minute(run: Path, minutes: int) -> list[float]:
    """% of follower ticks missed in each simulated minute (gaps in the agents' ``k``)."""
    sc = config.load(run / "scenario.toml")
    per_min = round(60.0 / sc.dt_s)
    seen = np.zeros(minutes)
    for i in range(1, sc.n + 1):
        cols, a = read_csv(run / f"agent{i}.csv")
        ks = a[:, cols.index("k")].astype(int)
        ks = ks[(ks >= 0) & (ks < minutes * per_min)]
        seen += np.bincount(np.unique(ks) // per_min, minlength=minutes)[:minutes]
    return [float(100.0 * (1.0 - s / (per_min * sc.n))) for s in seen]


def soak(
    minutes: int, count: int, instance: int, sample_s: float, out: Path, safety: float | None
) -> dict:
    """Fly, watch, report (the module docstring); returns the per-minute table. The flight's
    wall window: from the first sample that sees ``agent1.csv`` (opened at the common start)
    to the first that sees ``agent1.json`` (written after the last tick)."""
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", "--count", str(count), "--topology",
           "random", "--realtime", "--duration", str(60 * minutes), "--instance", str(instance),
           "--no-figures", "--out", str(out)]  # fmt: skip
    if safety is not None:
        cmd += ["--safety", str(safety)]
    out.parent.mkdir(parents=True, exist_ok=True)
    log = open(out.parent / f"{out.name}.launch.log", "w")  # noqa: SIM115
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    samples: list[dict] = []  # wall t, sim minute (from the newest agent log), per process
    t0 = time.monotonic()
    try:
        while proc.poll() is None:
            time.sleep(sample_s)
            procs = {}
            for pid, name in _children(proc.pid).items():
                s = _sample(pid)
                if s is not None and (name in ("launcher", "sitl", "router") or "agents" in name):
                    procs[f"{name} [{pid}]"] = s
            samples.append(
                {
                    "wall_s": time.monotonic() - t0,
                    "bytes": _bytes(out) if out.exists() else 0,
                    "procs": procs,
                    "flying": (out / "agent1.csv").exists(),
                    "done": (out / "agent1.json").exists(),
                }
            )
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait()
        log.close()
    m = json.loads((out / "metrics.json").read_text())
    start = next((i for i, s in enumerate(samples) if s["flying"]), 0)
    end = next((i for i, s in enumerate(samples) if s["done"]), len(samples))
    fly = samples[start:end] or samples[-1:]
    span = max(fly[-1]["wall_s"] - fly[0]["wall_s"], 1e-9)
    missed = missed_per_minute(out, minutes)
    rows = []
    for k in range(minutes):
        lo, hi = fly[0]["wall_s"] + span * k / minutes, fly[0]["wall_s"] + span * (k + 1) / minutes
        inside = [s for s in fly if lo <= s["wall_s"] <= hi] or fly[-1:]
        before = [s for s in fly if s["wall_s"] < lo] or fly[:1]
        rows.append(
            {
                "minute": k + 1,
                "missed_pct": missed[k],
                "procs": inside[-1]["procs"],
                "log_bytes": inside[-1]["bytes"] - (before[-1]["bytes"] if k else 0),
            }
        )
    first, last = rows[0]["procs"], rows[-1]["procs"]
    growth = {
        name: {
            "rss_growth_pct": 100.0 * (last[name][0] / first[name][0] - 1.0),
            "fd_change": last[name][1] - first[name][1],
        }
        for name in first
        if name in last
    }
    return {
        "minutes": rows,
        "growth_after_minute_1": growth,
        "consensus": m.get("consensus"),
        "separation_min_m": m["separation"]["min_m"],
        "exit": proc.returncode,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=int, default=3)
    ap.add_argument("--count", type=int, default=16)
    ap.add_argument("--instance", type=int, default=7)
    ap.add_argument("--sample", type=float, default=5.0, help="wall seconds between samples")
    ap.add_argument("--safety", type=float, help="the separation layer's r (0: off; default on)")
    ap.add_argument("--out", type=Path, help="the run folder (default: a temporary one)")
    ap.add_argument("--json", type=Path, help="also write the result here")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="soak-")) / "run"
    print(f"uptime: {os.getloadavg()}; run folder {out}", flush=True)
    res = soak(args.minutes, args.count, args.instance, args.sample, out, args.safety)
    print(f"uptime: {os.getloadavg()}; exit {res['exit']}; consensus {res['consensus']}")
    for r in res["minutes"]:
        procs = ", ".join(f"{n} {rss:.0f} MiB {fd} fds" for n, (rss, fd) in r["procs"].items())
        print(
            f"minute {r['minute']}: missed {r['missed_pct']:.2f} %, log "
            f"{r['log_bytes'] / 1e6:.1f} MB; {procs}"
        )
    for n, g in res["growth_after_minute_1"].items():
        print(f"  {n}: RSS {g['rss_growth_pct']:+.1f} % after minute 1, fds {g['fd_change']:+d}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0 if res["exit"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
