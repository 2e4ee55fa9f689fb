"""The separation layer in the launched agents (docs/safety.md): SITL + agent processes over
MAVLink/UDP and Zenoh, judged from the SITL's own plant log.

The swarm: ``--count 8 --topology random`` with its wedge drawn at 0.55 of the preset's size
in one altitude layer (slots 1.65 m apart, r = 1 m), so that the field, spawned for the
full-size wedge, closes in and two vehicles pass within centimetres of each other without
the layer (a plain ``--count`` wedge keeps 3.8 m and never needs it). With the layer on: no
pair of airborne vehicles closer than r at any tick of the plant log, from take-off to
landing, the layer having acted, consensus reached, and the launched run equal to the
reference simulation with the float32 wire; its negative control, the layer off: a pair closer
than r."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from system_testlib import FAST_SETUP

from swarm_ctl import config, sim
from swarm_ctl.launch import launch, merge, scenario_data
from swarm_ctl.logio import read_csv

pytestmark = pytest.mark.timeout(600)

COUNT, SCALE, R_M = 8, 0.55, 1.0


def compact_swarm(path: Path, radius_m: float, duration_s: float, layers: int = 1) -> Path:
    """The generated swarm of the module docstring, r = ``radius_m`` (0: the layer off), in
    ``layers`` altitude layers 2 m apart."""
    over = config.merge(FAST_SETUP, {"safety": {"min_separation_m": radius_m}})
    if layers > 1:  # the common start late enough for the top layer's climb
        over = config.merge(over, {"swarm": {"start_s": 4.0 + 2.0 * layers}})
    _, data = scenario_data("paper", count=COUNT, duration_s=duration_s, overrides=over)
    fm = data["formation"]
    fm["offsets"] = [[SCALE * dx, SCALE * dy] for dx, dy in fm["offsets"]]
    fm["layers"] = layers
    path.write_text(config.dump_toml(data))
    return path


def airborne_min_distance(run: Path) -> tuple[float, int, tuple[int, int]]:
    """The smallest 3-D distance (m) between two vehicles both armed and off the ground
    (alt > 0.1 m) at one tick, over the whole plant log; its tick and pair."""
    cols, a = read_csv(run / "sitl" / "plant.csv")
    c = {n: i for i, n in enumerate(cols)}
    up = a[(a[:, c["armed"]] > 0) & (a[:, c["alt_m"]] > 0.1)]
    best = (np.inf, -1, (-1, -1))
    ticks = up[:, c["tick"]].astype(int)
    order = np.argsort(ticks, kind="stable")
    up, ticks = up[order], ticks[order]
    cuts = np.flatnonzero(np.diff(ticks)) + 1
    for rows in np.split(up, cuts):
        if len(rows) < 2:
            continue
        p = rows[:, [c["x_m"], c["y_m"], c["alt_m"]]]
        d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
        d[np.diag_indices(len(p))] = np.inf
        i, j = np.unravel_index(np.argmin(d), d.shape)
        if d[i, j] < best[0]:
            veh = rows[:, c["vehicle"]].astype(int)
            best = (float(d[i, j]), int(rows[0, c["tick"]]), (int(veh[i]), int(veh[j])))
    return best


def test_launched_layer_keeps_every_airborne_pair_apart_and_reaches_consensus(
    tmp_path, port_offset
):
    """The default process shape (on two CPUs one process: every state in memory)."""
    sc_path = compact_swarm(tmp_path / "compact.toml", R_M, 30.0)
    m = launch(sc_path, tmp_path / "on", port_offset=port_offset, figures=False, quiet=True,
               agents_per_process="auto")  # fmt: skip
    assert not m["failed"], m["failed"]
    assert m["lockstep"]["deterministic"], m["lockstep"]
    sc = config.load(tmp_path / "on" / "scenario.toml")
    d, tick, pair = airborne_min_distance(tmp_path / "on")
    assert d >= R_M, f"vehicles {pair} {d:.3f} m apart at tick {tick}"
    sf = m["safety"]
    assert sf["applied"] and sf["held"], sf
    assert sf["active_ticks"] > 0 and sf["du_max"] > 0.0, sf  # premise: the layer acted
    assert sf["us_per_tick"] > 0.0, sf
    assert m["consensus"]["reached"], m["consensus"]
    assert all(a["safety"]["ticks"] == sc.steps for i, a in m["agents"].items() if i != "0")
    # lock-step: the launched run is the reference simulation's, with the layer
    got = merge(sc, tmp_path / "on")
    ref = sim.simulate(sc, wire_float32=True)
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert ref.safety_active is not None and got.safety_active is not None
    assert (got.safety_active == ref.safety_active).all()


def test_over_zenoh_the_layer_acts_from_the_first_tick_and_equals_the_reference(
    tmp_path, port_offset
):
    """Three processes of three agents: a process-mate's state comes in memory, the others'
    over Zenoh (the wildcard subscription). The layer acts from the first tick (the spawn
    field is inside R of the compact slots), so 1 s of flight proves the path; nothing is
    dropped as a stray state."""
    sc_path = compact_swarm(tmp_path / "compact.toml", R_M, 1.0)
    m = launch(sc_path, tmp_path / "run", port_offset=port_offset, figures=False, quiet=True,
               agents_per_process=3)  # fmt: skip
    assert not m["failed"], m["failed"]
    assert m["lockstep"]["deterministic"], m["lockstep"]
    assert m["safety"]["active_ticks"] > 0, m["safety"]
    assert not m["neighbour_drops"], m["neighbour_drops"]
    sc = config.load(tmp_path / "run" / "scenario.toml")
    got = merge(sc, tmp_path / "run")
    ref = sim.simulate(sc, wire_float32=True)
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert (got.safety_active == ref.safety_active).all()


def test_negative_control_without_the_layer_a_pair_comes_closer_than_r(tmp_path, port_offset):
    sc_path = compact_swarm(tmp_path / "compact.toml", 0.0, 3.0)
    m = launch(sc_path, tmp_path / "off", port_offset=port_offset, figures=False, quiet=True,
               agents_per_process="auto")  # fmt: skip
    assert not m["failed"], m["failed"]
    assert not m["safety"]["enabled"]
    d, tick, pair = airborne_min_distance(tmp_path / "off")
    assert d < R_M, f"closest airborne pair {pair}: {d:.3f} m at tick {tick}"
    assert not any("safety" in a for a in m["agents"].values())


def test_the_plant_log_judge_sees_a_close_pair(tmp_path):
    """The judge itself: two armed vehicles 0.5 m apart in the air at one tick, a third on
    the ground beside them (not airborne: not counted)."""
    (tmp_path / "sitl").mkdir()
    cols = "tick,t_s,vehicle,sysid,mode,armed,x_m,y_m,theta_rad,alt_m,v_cmd_m_s,w_cmd_rad_s,"
    cols += "v_m_s,w_rad_s,d1_m_s,d2_rad_s,wind_k"
    rows = [cols]
    for tick, (v, x, alt, armed) in itertools.product(
        (1, 2), [(0, 0.0, 2.0, 1), (1, 0.5, 2.0, 1), (2, 0.1, 0.0, 1), (3, 0.2, 2.0, 0)]
    ):
        x = x if tick == 2 else 5.0 * v
        rows.append(f"{tick},0,{v},{v + 1},4,{armed},{x},0,0,{alt},0,0,0,0,0,0,0")
    (tmp_path / "sitl" / "plant.csv").write_text("\n".join(rows) + "\n")
    d, tick, pair = airborne_min_distance(tmp_path)
    assert (round(d, 6), tick, pair) == (0.5, 2, (0, 1))


def test_the_paper_launched_with_safety_1_is_held_apart_and_says_so(tmp_path, port_offset):
    """``swarm-ctl launch CONFIG --safety 1`` (the command line, a real process tree) on the
    paper's scenario (its slots all on the leader): the verdict line says the swarm was held
    apart, the plant log agrees, and the layer acted (the followers start 1.12 m from the
    leader, R = 1.5 m on the look-ahead points)."""
    data = config.merge(tomllib.loads(config.resolve("paper").read_text()), FAST_SETUP)
    sc_path = tmp_path / "paper_fast.toml"
    sc_path.write_text(config.dump_toml(data))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", str(sc_path), "--safety", "1",
           "--duration", "3", "--port-offset", str(port_offset), "--no-figures", "--out",
           str(out)]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    last = r.stdout.strip().splitlines()[-1]
    assert "held apart (min" in last and "NOT held apart" not in last, last
    d, tick, pair = airborne_min_distance(out)
    assert d >= R_M, f"vehicles {pair} {d:.3f} m apart at tick {tick}"
    m = json.loads((out / "metrics.json").read_text())
    assert m["safety"]["active_ticks"] > 0, m["safety"]


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_multicopter_launch_with_the_layer_acting_equals_the_reference(
    tmp_path, port_offset, personality
):
    """configs/paper-multicopter.toml with r = 1 m (its followers start 1.12 m from the leader,
    inside R): the layer moves the forward and the lateral command from the first ticks, and
    the launched run is the reference's to 1e-6, every changed tick the same; no airborne pair
    below r."""
    over = config.merge(FAST_SETUP, {"safety": {"min_separation_m": R_M}})
    m = launch("paper-multicopter", tmp_path, port_offset=port_offset, overrides=over,
               duration_s=2.0, personality=personality, figures=False, quiet=True)  # fmt: skip
    assert not m["failed"], m["failed"]
    assert m["lockstep"]["deterministic"], m["lockstep"]
    assert m["safety"]["active_ticks"] > 0, m["safety"]
    sc = config.load(tmp_path / "scenario.toml")
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert (got.safety_active == ref.safety_active).all()
    d, tick, pair = airborne_min_distance(tmp_path)
    assert d >= R_M, f"vehicles {pair} {d:.3f} m apart at tick {tick}"


def test_a_layered_swarm_batched_in_one_process_flies_and_equals_the_reference(
    tmp_path, port_offset
):
    """``--count 16 --topology random`` (a wedge in three layers), its sixteen followers
    stepped as one batch in one process, each watching only its own layer (five or six
    others): the layer's QP is called with members that see different numbers of vehicles
    (from 1.9 s on; this once stopped the launch there), and the run equals the reference."""
    fast = config.merge(FAST_SETUP, {"swarm": {"start_s": 8.0}})  # the top layer: 6 m
    m = launch("paper", tmp_path, port_offset=port_offset, overrides=fast, count=16,
               duration_s=2.5, figures=False, quiet=True, agents_per_process="auto")  # fmt: skip
    assert not m["failed"], m["failed"]
    sc = config.load(tmp_path / "scenario.toml")
    assert sc.safety.enabled and m["safety"]["applied"], m["safety"]
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
