"""A launch people can trust, with real processes: two launches at once, Ctrl-C mid-flight."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from system_testlib import FAST_SETUP, ctrl_c_when, processes_with, wait_for

from swarm_ctl import config
from swarm_ctl.launch import tail_row as _tail_row
from swarm_ctl.logio import read_csv

pytestmark = pytest.mark.timeout(240)


def fast_scenario(tmp_path: Path) -> Path:
    """configs/paper.toml with the tests' fast setup, as a file the CLI can take."""
    import tomllib

    data = config.merge(tomllib.loads(config.resolve("paper").read_text()), FAST_SETUP)
    path = tmp_path / "fast.toml"
    path.write_text(config.dump_toml(data))
    return path


def cli(cwd: Path, *args: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "swarm_ctl", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)  # fmt: skip


def test_two_launches_started_together_one_runs_the_other_refuses_at_once(tmp_path, port_offset):
    """Same defaults (same ports, default run folders): the second is refused in one line
    naming the port and --instance, before the first has finished; the first's folder is
    complete and the only one."""
    sc_file = fast_scenario(tmp_path)
    args = (str(sc_file), "--duration", "2", "--no-figures", "--port-offset", str(port_offset))
    a, b = cli(tmp_path, "launch", *args), cli(tmp_path, "launch", *args)
    t0 = time.monotonic()
    done = {}
    while len(done) < 2:
        for name, p in (("a", a), ("b", b)):
            if name not in done and p.poll() is not None:
                done[name] = (time.monotonic() - t0, p.returncode, *p.communicate())
        time.sleep(0.05)  # polling two child processes
    codes = sorted(rc for _, rc, _, _ in done.values())
    assert codes == [0, 2], done
    (t_ok, _, out_ok, _), (t_no, _, _, err_no) = sorted(done.values(), key=lambda d: d[1])
    assert t_no < t_ok  # refused at once, not after the first run
    lines = err_no.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarm-ctl: error: port "), lines
    assert "--instance 1" in lines[0]
    folders = [p for p in (tmp_path / "runs" / "paper").iterdir() if p.name != "latest"]
    assert len(folders) == 1
    run = folders[0]
    assert (tmp_path / "runs" / "paper" / "latest").resolve() == run.resolve()
    for f in ("trajectory.csv", "metrics.json", "scenario.toml", "sitl/plant.csv"):
        assert (run / f).exists(), f
    m = json.loads((run / "metrics.json").read_text())
    assert m["steps"] == 400 and not m["failed"]
    assert out_ok.strip().splitlines()[-1].startswith("consensus: NOT reached")  # 2 s is short


def test_ctrl_c_mid_flight_lands_every_vehicle_keeps_partial_results_and_exits_130(
    tmp_path, port_offset
):
    """SIGINT to the launcher's process group (what a terminal sends) at t ≈ 15 s of a 30 s
    run: the agents hold and land while the SITL flies on, every vehicle ends disarmed on
    the ground, the partial trajectory, metrics and figures are written, exit status 130,
    and no process is left."""
    sc_file = fast_scenario(tmp_path)
    out = tmp_path / "run"
    p = cli(tmp_path, "launch", str(sc_file), "--duration", "30", "--out", str(out),
            "--port-offset", str(port_offset), start_new_session=True)  # fmt: skip

    def flown_s() -> float:
        row = _tail_row(out / "agent1.csv")  # its last tick's k (ticks since the start)
        return 0.0 if row is None else int(row[1]) * 0.005

    stdout, stderr = ctrl_c_when(p, lambda: flown_s() >= 15.0, 150, "never reached t = 15 s")
    assert p.returncode == 130, stderr
    lines = stdout.strip().splitlines()
    assert any(ln.strip().startswith("interrupted at t = ") for ln in lines), lines
    assert "all vehicles landed and disarmed" in stdout
    assert lines[-1].startswith("consensus: ")
    m = json.loads((out / "metrics.json").read_text())
    assert 14.0 < m["interrupted_at_s"] < 29.0 and m["landed"] is True
    assert m["steps"] == round(m["interrupted_at_s"] / 0.005)
    rows = np.genfromtxt(out / "trajectory.csv", delimiter=",", skip_header=1)
    assert rows.shape[0] == m["steps"] * 4 and np.isfinite(rows[:, 3:5]).all()
    for png in ("trajectory", "state_errors", "disturbance"):
        assert (out / f"{png}.png").stat().st_size > 10_000
    # the plant's last tick: every vehicle disarmed on the ground (the SITL ran until then)
    cols, plant = read_csv(out / "sitl" / "plant.csv")
    last = plant[plant[:, cols.index("tick")] == plant[:, cols.index("tick")].max()]
    assert len(last) == 4
    assert (last[:, cols.index("armed")] == 0).all()
    assert (last[:, cols.index("alt_m")] < 0.1).all()
    for i in range(4):  # every agent ended by itself (hold, land), none was killed
        assert json.loads((out / f"agent{i}.json").read_text())["steps"] > 0
    assert wait_for(lambda: not processes_with(str(out)), 15), processes_with(str(out))


def test_ctrl_c_during_the_setup_lands_the_vehicles_already_in_the_air(tmp_path, port_offset):
    """SIGINT while the vehicles climb (before the swarm's start): the agents leave the
    lock-step contract (the SITL's clock no longer waits for them at the start barrier) and
    land; every vehicle ends disarmed on the ground, exit 130, no process left."""
    from swarm_ctl.launch import plant_armed

    sc_file = fast_scenario(tmp_path)
    out = tmp_path / "run"
    p = cli(tmp_path, "launch", str(sc_file), "--duration", "30", "--out", str(out),
            "--no-figures", "--port-offset", str(port_offset), start_new_session=True)  # fmt: skip

    def climbing() -> bool:
        armed = plant_armed(out / "sitl" / "plant.csv", 4)
        return bool(armed and any(armed)) and not (out / "agent1.csv").exists()

    stdout, stderr = ctrl_c_when(p, climbing, 150, "no vehicle was seen armed before the start")
    assert p.returncode == 130, stderr
    assert "interrupted at t = " in stdout, stdout
    cols, plant = read_csv(out / "sitl" / "plant.csv")
    armed = plant[:, cols.index("armed")]
    assert armed.max() == 1  # something was in the air when the signal came
    last = plant[plant[:, cols.index("tick")] == plant[:, cols.index("tick")].max()]
    assert len(last) == 4
    assert (last[:, cols.index("armed")] == 0).all()
    assert (last[:, cols.index("alt_m")] < 0.1).all()
    # one log per agent process, whichever shape the launcher chose for the four agents
    agent_logs = sorted((out / "logs").glob("agent*.log"))
    assert agent_logs, sorted(p.name for p in (out / "logs").iterdir())
    logs = "".join(f.read_text() for f in agent_logs)
    assert "stopped during the setup: landing" in logs
    assert wait_for(lambda: not processes_with(str(out)), 15), processes_with(str(out))


def test_a_launched_formation_equals_the_reference_simulation(tmp_path, port_offset):
    """--count with a formation: the agents' X − δ frame (and their altitude layers) give the
    same flight as the in-process reference with the float32 wire model."""
    from swarm_ctl import sim
    from swarm_ctl.launch import launch, merge

    over = config.merge(FAST_SETUP, {"swarm": {"start_s": 8.0}})  # the top layer climbs 6 m
    m = launch("paper", tmp_path, port_offset=port_offset, overrides=over,
               duration_s=1.5, figures=False, quiet=True, count=3, topology="ring",
               seed=4, formation="wedge")  # fmt: skip
    assert not m["failed"], m
    sc = config.load(tmp_path / "scenario.toml")
    assert sc.n == 3 and sc.formation.preset == "wedge" and any(sc.formation.offsets[0])
    agents = {
        k: {x: a.get(x) for x in ("missing_neighbour_ticks", "missed_ticks", "sample_timeouts")}
        for k, a in m["agents"].items()
    }
    assert m["lockstep"]["deterministic"], (m["lockstep"], agents)  # why, if not
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert np.max(np.abs(got.x_hat - ref.x_hat)) <= 1e-6  # logged back in the world frame
    # each vehicle flew at its layer's altitude (the plant's own altitude)
    np.testing.assert_allclose(got.alt_m[-1, 0], sc.altitudes(), atol=0.05)
    assert m["separation"]["min_m"] > 1.0 and len(set(sc.altitudes())) == 3


def _ignore_sigint() -> None:  # runs in the child before exec
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def test_a_second_ctrl_c_stops_everything_at_once(tmp_path, port_offset):
    """Also for a launcher started in the background (`&` in a script starts it with SIGINT
    ignored): it takes Ctrl-C all the same."""
    sc_file = fast_scenario(tmp_path)
    out = tmp_path / "run"
    err = tmp_path / "stderr.txt"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", str(sc_file), "--duration", "30",
           "--out", str(out), "--no-figures", "--port-offset", str(port_offset)]  # fmt: skip
    with open(err, "w") as fh:
        p = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=fh,
                             start_new_session=True, preexec_fn=_ignore_sigint)  # fmt: skip
    try:
        assert wait_for(lambda: _tail_row(out / "agent1.csv") is not None, 120), "never started"
        os.killpg(p.pid, signal.SIGINT)
        # the launcher has taken the first one (two signals sent at once may merge into one)
        assert wait_for(lambda: "launch: interrupted" in err.read_text(), 30)
        os.killpg(p.pid, signal.SIGINT)
        t0 = time.monotonic()
        p.wait(30)
        assert time.monotonic() - t0 < 15  # no landing, no merge
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    text = err.read_text()
    assert p.returncode == 130, text
    assert "stopped at once (second interrupt)" in text
    assert json.loads((out / "metrics.json").read_text())["aborted"] is True
    assert not (out / "trajectory.csv").exists()
    assert wait_for(lambda: not processes_with(str(out)), 15), processes_with(str(out))


def test_forged_states_stamped_far_ahead_are_dropped_counted_and_the_flight_is_unchanged(
    tmp_path, port_offset
):
    """Without TLS, a peer floods the leader's state key with well-formed states stamped with
    a tick of 10⁹. They are dropped as "future" and counted in metrics.json; stored, they
    would have made every genuine leader state "stale" and locked the leader out of agent 1
    (the flight would hold instead of following): it flies exactly as the reference."""
    import threading

    import zenoh

    from swarm_ctl import report, sim
    from swarm_ctl.launch import launch, merge
    from transports import StateMsg, encode
    from transports.zenoh_transport import local_peer_config, state_key

    base = config.SwarmConfig().zenoh_base_port + port_offset
    conf = local_peer_config("paper", 9, base, [0, 1, 2, 3, 9])
    stop, sent = threading.Event(), []

    def forge() -> None:
        with zenoh.open(conf) as session:
            key, k = state_key("paper", 0), 0
            while not stop.wait(0.001):
                session.put(key, encode(StateMsg(0, 10**9 + k, 0.0, 5.0, 5.0, 0.0)))
                k += 1
            sent.append(k)

    thread = threading.Thread(target=forge, daemon=True)
    thread.start()
    try:
        m = launch("paper", tmp_path, port_offset=port_offset, overrides=FAST_SETUP,
                   duration_s=1.5, figures=False, quiet=True)  # fmt: skip
    finally:
        stop.set()
        thread.join(10)
    assert not m["failed"], m
    assert sent and sent[0] > 1000  # premise: the flood ran
    assert m["neighbour_drops"].get("future", 0) > 100, m["neighbour_drops"]
    assert report.lockout_line(m) == ""
    assert "future" in report.attacks_line(m)
    sc = config.load(tmp_path / "scenario.toml")
    got = merge(sc, tmp_path)
    assert np.max(np.abs(got.pose - sim.simulate(sc, wire_float32=True).pose)) <= 1e-6
