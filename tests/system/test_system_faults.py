"""Process faults on the 6-follower scenario (redundant paths): a follower killed with SIGKILL
mid-run, a second one killed so that a third loses every path to the leader, and the first
restarted with --rejoin. Real processes, lock-step, Zenoh liveliness, PX4 failsafes."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from system_testlib import FAST_SETUP, processes_with, wait_for

from swarm_ctl import config
from swarm_ctl.launch import merge
from swarm_ctl.logio import read_csv

# the waits below end when the run is stuck (STALL_S without any change), not at a fixed time:
# this is only the last resort against a hang of the test itself
pytestmark = pytest.mark.timeout(1200)

STALL_S = 60.0  # a launched run whose files change for this long is stuck, not slow


def run_activity(out: Path) -> tuple:
    """What changes while a launched run makes progress: the size of every file of its folder,
    its logs and the SITL's logs (the plant log and the .tlogs grow with every tick and every
    message, set-up included; each agent's CSV with its ticks)."""
    sizes: list[tuple[str, int]] = []
    for d in (out, out / "logs", out / "sitl"):
        with contextlib.suppress(OSError):
            sizes += [(f.name, f.stat().st_size) for f in sorted(d.iterdir()) if f.is_file()]
    return tuple(sizes)


def wait_flying(out: Path, cond, what: str) -> None:
    """Wait until ``cond()`` holds while the run makes progress. A loaded machine makes the run
    slower, and no fixed deadline is right for every load (120 s to set up and fly 1000 ticks
    failed at load 30): only a run that changed nothing for STALL_S fails, naming ``what``."""
    last, changed = None, time.monotonic()
    while not cond():
        now = run_activity(out)
        if now != last:
            last, changed = now, time.monotonic()
        elif time.monotonic() - changed > STALL_S:
            raise AssertionError(f"{what}: the run changed nothing for {STALL_S:g} s")
        time.sleep(0.05)


def last_k(out: Path, i: int) -> int:
    cols, rows = read_csv(out / f"agent{i}.csv")
    return int(rows[-1, cols.index("k")]) if len(rows) else -1


def agent_pid(out: Path, i: int) -> int | None:
    for pid in processes_with(f"{out}/scenario.toml --id {i} ", skip_launcher=True):
        return pid
    return None


def test_kill_follower_cut_off_another_restart_and_regain_consensus(tmp_path, port_offset):
    out = tmp_path / "run"
    with open(config.resolve("six_followers"), "rb") as fh:
        data = config.merge(tomllib.load(fh), FAST_SETUP)  # 2 m altitude, start at 5 s
    scenario = tmp_path / "six_fast.toml"
    scenario.write_text(config.dump_toml(data))
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", str(scenario), "--out", str(out),
           "--duration", "20", "--port-offset", str(port_offset), "--no-figures",
           "--agents-per-process", "1"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    launcher = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)  # fmt: skip
    lines: list[tuple[float, str]] = []

    def pump() -> None:
        assert launcher.stderr is not None
        buf = ""
        while True:
            ch = launcher.stderr.read(1)
            if not ch:
                return
            buf += ch
            if ch in "\n\r":
                lines.append((time.monotonic(), buf.strip()))
                buf = ""

    threading.Thread(target=pump, daemon=True).start()
    rejoined = None
    try:
        wait_flying(
            out,
            lambda: (out / "agent6.csv").exists() and last_k(out, 6) >= 1000,
            "follower 6 never reached k = 1000",
        )
        # 1. kill -9 follower 4 (3 and 5 still reach the leader without it; 6 through 5)
        pid4 = agent_pid(out, 4)
        assert pid4 is not None
        os.kill(pid4, signal.SIGKILL)
        t_kill = time.monotonic()
        assert wait_for(lambda: any("agent4 died" in ln for _, ln in lines), 5), lines[-3:]
        t_rep = next(t for t, ln in lines if "agent4 died" in ln)
        assert t_rep - t_kill < 5.0  # reported at once (polled every 50 ms; figure printed)
        print(f"\n[recovery] kill -9 agent4 -> launcher report: {1e3 * (t_rep - t_kill):.0f} ms")
        k_kill = last_k(out, 6)
        wait_flying(out, lambda: last_k(out, 6) >= k_kill + 600, "the others stopped")
        # 2. kill follower 5 too: follower 6 (in-neighbours 4 and 5) has no path left
        os.kill(agent_pid(out, 5), signal.SIGKILL)
        log6 = out / "logs" / "agent6.log"
        wait_flying(
            out,
            lambda: "no path to the leader" in log6.read_text(),
            "follower 6 never said it was cut off",
        )
        # the tick it was noticed, as the agent says it (its CSV is written in blocks of rows:
        # the last row on disk may be a block behind)
        k_cut = int(re.search(r"no path to the leader at k = (\d+)", log6.read_text())[1])
        wait_flying(out, lambda: last_k(out, 6) >= k_cut + 400, "follower 6 stopped holding")
        # the killed agents' logs are readable up to their last complete row
        for dead in (4, 5):
            dcols, drows = read_csv(out / f"agent{dead}.csv")
            assert len(drows) > 500 and np.isfinite(drows[:, dcols.index("x")]).all()
        cols, rows = read_csv(out / "agent6.csv")
        held = rows[rows[:, cols.index("k")] >= k_cut]
        assert len(held) >= 400 and np.all(held[:, cols.index("flags")].astype(int) & 2)  # HOLDING
        # 3. restart follower 4: it resumes its vehicle in the air and rejoins
        rejoin = [sys.executable, "-m", "swarm_ctl", "agent", str(out / "scenario.toml"),
                  "--id", "4", "--run-dir", str(out), "--rejoin"]  # fmt: skip
        t_restart = time.monotonic()
        with open(out / "logs" / "agent4.rejoin.log", "wb") as fh:
            rejoined = subprocess.Popen(rejoin, env=env, stdout=fh, stderr=subprocess.STDOUT)
        wait_flying(out, lambda: "path to the leader restored"
                    in (out / "logs" / "agent6.log").read_text(), "no path restored")  # fmt: skip
        print(
            f"[recovery] restart of agent4 -> agent6's path restored: "
            f"{time.monotonic() - t_restart:.2f} s (process start, link, Zenoh)"
        )
        wait_flying(out, lambda: launcher.poll() is not None, "the launcher did not end")
        wait_flying(out, lambda: rejoined.poll() is not None, "the rejoined agent did not end")
    finally:
        for p in (launcher, rejoined):
            if p is not None and p.poll() is None:
                p.kill()
        for pid in processes_with(str(out), skip_launcher=True):
            os.kill(pid, signal.SIGKILL)
    assert launcher.returncode == 1  # processes died: reported as a failure
    assert rejoined.returncode == 0
    procs = json.loads((out / "processes.json").read_text())
    assert procs["abnormal"] == ["agent4", "agent5"]
    assert "restored weights" in (out / "logs" / "agent4.rejoin.log").read_text()
    # vehicle 4's failsafe (PX4: offboard lost > 1 s -> Hold) stopped it while its agent was dead
    with open(out / "sitl" / "plant.csv") as fh:
        plant = list(csv.DictReader(fh))
    modes4 = [row["mode"] for row in plant if row["vehicle"] == "4"]
    i_hold = modes4.index("AUTO.LOITER", modes4.index("OFFBOARD"))
    assert "OFFBOARD" in modes4[i_hold:]  # and the rejoined agent took it back
    sc = config.load(out / "scenario.toml")
    # follower 6 held and flew on in OFFBOARD throughout: the restarted agent 4, alive seconds
    # before its first state, never stalled it past the SITL's lock-step drop (its vehicle
    # then failed safe to Hold)
    n0 = round(sc.swarm.start_s / sc.dt_s)
    flown6 = {row["mode"] for row in plant
              if row["vehicle"] == "6" and n0 <= int(row["tick"]) < n0 + sc.steps}  # fmt: skip
    assert flown6 == {"OFFBOARD"}, flown6
    cols6, rows6 = read_csv(out / "agent6.csv")
    assert (np.diff(rows6[:, cols6.index("k")]) == 1).all()  # no tick of its own missed
    res = merge(sc, out)
    rel = res.pose[-1, 0, 1:, :2] - res.pose[-1, 0, :1, :2]
    err = np.linalg.norm(rel, axis=1)
    # consensus regained by everyone but the dead follower 5
    alive = [0, 1, 2, 3, 5]  # followers 1, 2, 3, 4, 6 (index = id - 1)
    assert err[alive].max() < 0.1, err
    assert err[4] > 0.5  # follower 5 stayed behind, its vehicle in Hold


def test_sitl_restart_agents_reconnect_and_fly_on(tmp_path, port_offset):
    """kill -9 of the SITL mid-run: the launcher restarts it (--restart-sitl), every agent sees
    its vehicle go silent, waits, reconnects, sets up again and flies the run; the first
    SITL's logs stay intact and the restarted one writes new files beside them."""
    out = tmp_path / "run"
    with open(config.resolve("paper"), "rb") as fh:
        data = config.merge(tomllib.load(fh), FAST_SETUP)
    # a 2-s silence timeout: above the SITL's hold of a tick (neighbour_wait_s + 1 s), or a
    # live agent would take a tick held for a late neighbour for a silent vehicle
    data["swarm"] = {**data["swarm"], "sample_timeout_s": 2.0, "neighbour_wait_s": 0.5}
    scenario = tmp_path / "paper_fast.toml"
    scenario.write_text(config.dump_toml(data))
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", str(scenario), "--out", str(out),
           "--duration", "8", "--port-offset", str(port_offset), "--no-figures",
           "--restart-sitl", "1", "--agents-per-process", "1"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    launcher = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_flying(
            out,
            lambda: (out / "agent3.csv").exists() and last_k(out, 3) >= 400,
            "agent 3 never reached k = 400",
        )
        sitl = [p for p in processes_with(str(out / "sitl.toml"), skip_launcher=True)]
        assert len(sitl) == 1
        os.kill(sitl[0], signal.SIGKILL)
        t_kill = time.monotonic()
        wait_flying(
            out,
            lambda: "vehicle back" in (out / "logs" / "agent3.log").read_text(),
            "agent 3's vehicle never came back",
        )
        print(
            f"\n[recovery] kill -9 SITL -> agent3 flying again: {time.monotonic() - t_kill:.2f} s"
            " (2 s silence timeout, restart, setup)"
        )
        wait_flying(out, lambda: launcher.poll() is not None, "the launcher did not end")
    finally:
        if launcher.poll() is None:
            launcher.kill()
        for pid in processes_with(str(out), skip_launcher=True):
            os.kill(pid, signal.SIGKILL)
    assert launcher.returncode == 1  # the SITL died: reported
    abnormal = json.loads((out / "processes.json").read_text())["abnormal"]
    logs = {p.name: p.read_text()[-2000:] for p in sorted((out / "logs").glob("agent*.log"))}
    assert abnormal == ["sitl"], logs
    for i in range(4):
        log = (out / "logs" / f"agent{i}.log").read_text()
        assert "waiting for the vehicle to come back" in log and "vehicle back" in log, log
        cols, rows = read_csv(out / f"agent{i}.csv")
        assert set(rows[:, cols.index("epoch")].astype(int)) == {0, 1}
    # the killed SITL's logs are readable up to their last complete record; the new SITL wrote
    # beside them: plant.csv whole lines only, every .tlog frame parses
    pcols, first = read_csv(out / "sitl" / "plant.csv")
    assert len(first) > 4 * 400 and np.isfinite(first[:, pcols.index("x_m")]).all()
    text = (out / "sitl" / "plant.csv").read_text()
    assert text.endswith("\n") or len(text.rsplit("\n", 1)[-1].split(",")) < len(pcols)
    for sysid in range(1, 5):
        tlog = mavutil.mavlink_connection(str(out / "sitl" / f"vehicle{sysid}.tlog"))
        n_msgs = 0
        while tlog.recv_match() is not None:
            n_msgs += 1
        assert n_msgs > 800  # telemetry and setpoints of the first life
        tlog.close()
    assert (out / "sitl" / "plant.1.csv").exists() and (out / "sitl" / "vehicle2.1.tlog").exists()
    m = json.loads((out / "metrics.json").read_text())
    assert m["steps"] == 1600 and m["consensus_metrics"]["peak_v"] is not None
