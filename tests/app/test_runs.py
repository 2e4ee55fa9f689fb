"""Run folders, locks, ports and instances, the generated swarm, verdicts: no process started."""

from __future__ import annotations

import json
import os
import socket
import tomllib

import numpy as np
import pytest

from swarm_ctl import cli, config, fleet, ports, report, runs, sim
from swarm_ctl.config import ConfigError
from swarm_ctl.launch import launch, scenario_data


def test_default_run_folders_are_new_timestamped_and_latest_points_at_the_newest(tmp_path):
    a = runs.new_run_dir("paper", tmp_path)
    b = runs.new_run_dir("paper", tmp_path)  # same second: a suffix, never the same folder
    assert a != b and a.parent == b.parent == tmp_path / "paper"
    assert a.name[:8].isdigit() and a.name.endswith("Z") and b.name.startswith(a.name)
    runs.point_latest(a)
    runs.point_latest(b)
    assert (tmp_path / "paper" / "latest").resolve() == b.resolve()


def test_a_locked_run_folder_refuses_a_second_run_in_one_line(tmp_path):
    with runs.RunLock(tmp_path):
        with pytest.raises(ConfigError) as exc:
            runs.RunLock(tmp_path).acquire()
        msg = str(exc.value)
        assert "\n" not in msg and f"pid {os.getpid()}" in msg and "--out" in msg
    runs.RunLock(tmp_path).acquire().release()  # free again once released


def test_instances_move_every_port_and_never_overlap():
    base = config.load("paper")
    blocks = []
    for inst in range(3):
        _, data = scenario_data("paper", instance=inst)
        sc = config.parse(data)
        config.check_ports(sc)
        blocks.append({p for _, _, p in ports.needed_ports(sc)} | {sc.swarm.gcs_port})
        assert sc.swarm.api_port_base == base.swarm.api_port_base + 100 * inst
    assert not (blocks[0] & blocks[1]) and not (blocks[1] & blocks[2])
    with pytest.raises(ConfigError, match=r"--instance = -1: must be >= 0"):
        ports.instance_offset(-1)


def free_block(start: int) -> int:
    """A port offset whose whole paper launch block is free and unlocked now (the machine is
    shared: other test sessions launch swarms too)."""
    for off in range(start, start + 20 * 37, 37):
        sc = config.parse(scenario_data("paper", port_offset=off)[1])
        if all(ports.port_free(proto, p) for _, proto, p in ports.needed_ports(sc)):
            try:
                ports.PortLock(sc).acquire().release()
            except ConfigError:
                continue
            return off
    raise AssertionError("no free port block")


def test_a_taken_port_is_named_with_its_holder_and_the_option_before_anything_starts(tmp_path):
    off = free_block(3300)
    _, data = scenario_data("paper", port_offset=off)
    sc = config.parse(data)
    port = sc.swarm.sitl_port_base + 2
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        with pytest.raises(ConfigError) as exc:
            launch("paper", tmp_path / "run", port_offset=off, quiet=True)
    msg = str(exc.value)
    assert f"udp 127.0.0.1:{port} (SITL vehicle 2)" in msg
    assert f"pid {os.getpid()}" in msg and "--instance 1" in msg
    assert not (tmp_path / "run").exists()  # nothing made, nothing started


def test_two_launches_on_the_same_ports_the_second_is_refused_by_the_port_lock():
    _, data = scenario_data("paper", port_offset=free_block(3500))
    sc = config.parse(data)
    first = ports.PortLock(sc).acquire()
    try:
        with pytest.raises(ConfigError, match=r"taken by another swarm-ctl launch .*--instance 1"):
            ports.PortLock(sc).acquire()
    finally:
        first.release()
    ports.PortLock(sc).acquire().release()


def test_sitl_sim_instance_moves_its_ports_and_a_bind_error_names_the_port(capsys):
    from sitl_sim import cli as sitl_cli
    from sitl_sim.config import SitlConfig

    d = SitlConfig()
    cfg = sitl_cli.with_instance(d, 3)
    assert cfg.api_local_port_base == d.api_local_port_base + 300
    assert cfg.gcs_local_port == d.gcs_local_port + 300
    assert cfg.gcs_remote_port == d.gcs_remote_port + 300
    # an instance whose first port is free (the machine is shared), then taken by us
    inst = next(i for i in range(7, 60) if ports.port_free("udp", d.api_local_port_base + 100 * i))
    port = sitl_cli.with_instance(d, inst).api_local_port_base
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        assert sitl_cli.main(["--instance", str(inst), "--max-ticks", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert f"udp 127.0.0.1:{port}" in err[0] and f"--instance {inst + 1}" in err[0]


@pytest.mark.parametrize("topology", fleet.TOPOLOGIES)
def test_count_makes_a_valid_swarm_with_a_spanning_tree_from_the_leader(topology):
    base = tomllib.loads(config.resolve("paper").read_text())
    for n in (1, 2, 5, 12):
        sc = config.parse(fleet.generate(base, n, topology, seed=3))
        assert sc.n == n and sc.graph.unreachable() == []
        assert len(sc.formation.offsets) == n
        config.check_ports(sc)  # 12 followers: the GCS port moved out of the agents' range
    a = fleet.generate(base, 6, topology, seed=1)
    assert a == fleet.generate(base, 6, topology, seed=1)  # seeded: the same swarm again
    if topology == "random":
        assert a["graph"] != fleet.generate(base, 6, topology, seed=2)["graph"]


def test_count_refuses_bad_numbers_in_one_line(tmp_path, capsys):
    assert cli.main(["simulate", "--count", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith(
        f"swarm-ctl: error: --count = 0: must be 1..{fleet.MAX_COUNT} followers"
    )
    assert len(err) == 1


def test_formation_offsets_are_reached_and_the_paper_keeps_delta_zero():
    base = tomllib.loads(config.resolve("paper").read_text())
    sc = config.parse(fleet.generate(base, 4, "chain", seed=0, formation="wedge"))
    res = sim.simulate(sc)
    m = report.run_metrics(res)
    assert m["consensus"]["reached"], m["consensus"]
    rel = res.pose[-1, 0, 1:, :2] - res.pose[-1, 0, :1, :2]
    np.testing.assert_allclose(rel, np.array(sc.formation.offsets), atol=0.05)
    assert m["separation"]["min_m"] > sc.formation.min_separation_m
    assert not m["separation"]["below_radius"]
    paper = config.load("paper")
    assert paper.formation.offsets == () and paper.formation.preset == "none"
    assert not paper.formation.offset_array(paper.n).any()


def test_verdict_lines_and_exit_status_of_simulate(tmp_path, capsys):
    m = cli.simulate_main("paper", tmp_path / "short", duration_s=2.0, figures=False,
                          progress=False)  # fmt: skip
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1].startswith("consensus: NOT reached (worst error ") and "at the end" in out[-1]
    assert "no figures" in out[-2] and not list((tmp_path / "short").glob("*.png"))
    assert m["consensus"]["worst_pos_m"] > 1.0
    meta = json.loads((tmp_path / "short" / "metrics.json").read_text())
    assert isinstance(meta["loop_s"], float) and meta["guard_resets"] == [0, 0, 0]
    assert meta["separation"]["below_radius"] is True  # δ = 0: the vehicles close in
    m = cli.simulate_main("paper", tmp_path / "long", duration_s=30.0, figures=False,
                          progress=False)  # fmt: skip
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f"consensus: reached at {m['consensus']['at_s']:.2f} s (band 5 %)"
    assert 10.0 < m["consensus"]["at_s"] < 30.0


def test_a_diverged_simulation_exits_non_zero(tmp_path, capsys):
    # the printed algorithm (raw gradients) with a 50x learning rate blows up at once
    doc = config.merge(tomllib.loads(config.resolve("paper").read_text()),
                       {"controller": {"preset": "literal"},
                        "learning": {"rho_critic": 5.0, "rho_actor": 5.0}})  # fmt: skip
    path = tmp_path / "bad.toml"
    path.write_text(config.dump_toml(doc))
    rc = cli.main(["simulate", str(path), "--duration", "5", "--no-figures",
                   "--out", str(tmp_path / "out")])  # fmt: skip
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == cli.EXIT_DIVERGED, out
    assert out[-1].startswith("consensus: NOT reached (diverged")


def test_metrics_skip_unrecorded_ticks_and_count_them():
    sc = config.load("paper", {"timing": {"duration_s": 15.0}})
    res = sim.simulate(sc)
    full = report.run_metrics(res)
    holes = np.zeros(res.t_s.size, dtype=bool)
    holes[100:1900:7] = True  # a real-time run's skipped ticks: NaN rows
    for a in (res.x_hat, res.d_hat, res.e, res.u_nom):
        a[holes] = np.nan
    m = report.run_metrics(res)
    assert m["missed_ticks"] == int(holes.sum()) > 0 and full["missed_ticks"] == 0
    o = m["observer_metrics"]["1"]
    assert all(np.isfinite(v) for v in o.values())
    assert abs(o["steady"] - full["observer_metrics"]["1"]["steady"]) < 1e-9  # holes before 10 s
    assert m["consensus"]["reached"] == full["consensus"]["reached"]


def test_a_lockstep_run_says_whether_it_is_the_reference_run(tmp_path):
    """From the SITL's final counters and the agents' summaries: every tick answered (the
    deterministic run) or what broke it."""
    from swarm_ctl.launch import lockstep_counters

    (tmp_path / "logs").mkdir()
    agents = {"0": {"missed_ticks": 0}, "1": {"missing_neighbour_ticks": 0, "missed_ticks": 0}}

    def verdict(fleet: dict, vehicles: list, agents: dict) -> dict:
        sitl = {"tick": 9, "fleet": fleet, "vehicles": vehicles}
        (tmp_path / "logs" / "sitl.log").write_text("sitl-sim: stopped " + json.dumps(sitl) + "\n")
        return {"lockstep": lockstep_counters(tmp_path, agents)["lockstep"]}

    m = verdict({"ticks": 900}, [{}, {}], agents)
    assert m["lockstep"]["deterministic"] and report.lockstep_line(m).startswith(
        "lock-step: every tick answered"
    )
    m = verdict({"lockstep_timeouts": 2}, [{}, {"lockstep_dropped": 1}],
                {**agents, "1": {"missing_neighbour_ticks": 5}})  # fmt: skip
    assert not m["lockstep"]["deterministic"]
    assert report.lockstep_line(m) == (
        "lock-step: NOT the reference run (tick timeouts 2, vehicles dropped 1, "
        "missing neighbour ticks 5)"
    )
    (tmp_path / "logs" / "sitl.log").write_text("killed before it stopped\n")
    m = {"lockstep": lockstep_counters(tmp_path, agents)["lockstep"]}
    assert not m["lockstep"]["deterministic"] and report.lockstep_line(m) == ""  # unknown


def test_lockout_and_refusals_are_reported_from_the_agents_counters(tmp_path):
    from swarm_ctl.launch import attack_counters

    (tmp_path / "logs").mkdir()
    sitl = {"tick": 9, "fleet": {"gcs_rx_unsigned": 2},
            "vehicles": [{"rx_unsigned": 5, "rx_bad_signature": 7, "rx_messages": 99}, {}]}  # fmt: skip
    (tmp_path / "logs" / "sitl.log").write_text("x\nsitl-sim: stopped " + json.dumps(sitl) + "\n")
    agents = {
        "0": {"steps": 100, "hold_ticks": 0, "link": {"bad_signature": 1, "samples": 100},
              "transport": {"dropped": {}}},
        "1": {"steps": 100, "hold_ticks": 90, "link": {},
              "transport": {"dropped": {"future": 5000, "stale": 1}}},
        "2": {"steps": 100, "hold_ticks": 10, "link": {}, "transport": {"dropped": {}}},
    }  # fmt: skip
    m = {"agents": agents, **attack_counters(tmp_path, agents)}
    assert m["rejected_mavlink"]["by_sitl"] == {"unsigned": 7, "bad_signature": 7}
    assert m["rejected_mavlink"]["by_agents"] == {"bad_signature": 1}
    assert m["neighbour_drops"] == {"future": 5000, "stale": 1}
    line = report.lockout_line(m)
    assert line.startswith("WARNING: neighbours locked out: UAV1 (90 % of ticks)")
    assert "UAV2" not in line and "future 5000" in line
    text = report.attacks_line(m)
    assert "unsigned 7" in text and "future 5000" in text
    assert report.lockout_line({"agents": {"1": {"steps": 100, "hold_ticks": 3}}}) == ""
    assert report.uncontrolled_line(m) == ""
    m["agents"]["2"]["uncontrolled_ticks"] = 25
    assert report.uncontrolled_line(m).endswith("UAV2 25 ticks (25 %)")


def test_the_cpu_line_says_what_the_launch_cpu_allows():
    """Lock-step: the RTF no schedule can beat on the CPUs; real time: the CPUs kept busy."""
    b = {"ticks": 900, "total_us": 4000.0, "processes": {"sitl": 800.0, "router": 300.0,
         "agent0": 400.0, "agents1-3": 2500.0}}  # fmt: skip
    m = {"cpu_per_tick": b, "dt_s": 0.005, "realtime": False}
    assert report.cpu_line(m, cpus=2) == (
        "cpu: 4.00 ms per tick (SITL 0.80, router 0.30, agents 2.90) on 2 CPU(s): "
        "no faster than 2.50x"
    )
    assert report.cpu_line({**m, "realtime": True}, cpus=2).endswith(": 0.80 of them busy at 1x")
    assert report.cpu_line({"dt_s": 0.005}) == ""  # no budget measured: no line
    assert report.cpu_line(m).endswith("x")  # this process's own CPUs by default
