"""The view's data path below the browser: the model, the agents' report, the live feeds over
real Zenoh sessions and a growing plant log, the replay of a run directory and the page's
data sources (a Bokeh document built in-process)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh
from bokeh.document import Document

from swarm_ctl import config
from swarm_ctl.agent import AgentSummary, view_report
from swarm_ctl.cli import simulate_main
from swarm_ctl.core import controller
from swarm_ctl.report import TRAJECTORY_COLUMNS, read_trajectory_csv
from swarm_ctl.view.live import PlantTail, ZenohFeed, agent_endpoints, viewer_config
from swarm_ctl.view.model import ViewModel
from swarm_ctl.view.page import Page
from swarm_ctl.view.replay import load_run
from transports import StateMsg, make_transport

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "transports"))
from polling import wait_until
from transport_testutil import free_base_port, unique_swarm_id

pytestmark = pytest.mark.timeout(60)
COL = {c: i for i, c in enumerate(TRAJECTORY_COLUMNS)}


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory) -> Path:
    """A short reference run directory (trajectory.csv; no scenario.toml, no agent logs)."""
    out = tmp_path_factory.mktemp("sim")
    simulate_main(None, out, duration_s=3.0, figures=False, progress=False)
    return out


def test_model_decimates_trails_and_orders_states():
    sc = config.load(None)
    m = ViewModel.for_scenario(sc)
    assert m.edges == [(0, 1), (2, 1), (3, 2), (1, 3)]
    for tick in range(100):  # 0.5 s at 200 Hz
        m.on_state(2, 1000 + tick, tick * 0.005, tick * 0.01, 0.0, 0.3, 0)
    m.on_state(2, 1050, 0.25, 99.0, 99.0, 0.0, 0)  # an old tick arriving late: ignored
    assert m.latest[2].x == pytest.approx(0.99) and m.latest[2].tick == 1099
    assert len(m.trail[2]) == 10  # 20 Hz
    assert m.trail[2].data["t"][:3] == pytest.approx([0.0, 0.05, 0.1])
    assert m.sim_time() == pytest.approx(0.495)
    m.on_state(9, 1, 0.0, 0.0, 0.0, 0.0, 0)  # agent 9 is not in the scenario: counted
    assert m.dropped == 1 and 9 not in m.latest


def test_model_edge_status_follows_the_reported_ages():
    sc = config.load(None)
    m = ViewModel.for_scenario(sc)
    assert set(m.edge_status().values()) == {"unknown"}
    lim = sc.swarm.max_neighbour_age_s
    base = {"e": [0.3, 0.4, 0.1], "d_hat": [1.0, 2.0], "wc_norm": 1.0, "wa_norm": 2.0, "J_hat": 3.0}
    m.on_aux(1, {"t_s": 0.0, **base, "ages": {"0": 0.0, "2": None}})
    m.on_aux(3, {"t_s": 0.0, **base, "ages": {"1": 0.6 * lim}})
    m.on_aux(2, {"t_s": 0.0, **base, "ages": {"3": 2 * lim}})
    st = m.edge_status()
    assert st == {(0, 1): "ok", (2, 1): "missing", (3, 2): "missing", (1, 3): "stale"}
    m.on_aux(1, {"t_s": 0.1, **base, "ages": {"0": 0.0, "2": 0.0}})
    assert m.edge_status()[(2, 1)] == "ok" and m.edge_status(0.05)[(2, 1)] == "missing"
    assert m.follower[1].data["e_xy"] == [0.5, 0.5]


def test_agent_view_report_carries_the_controller_outputs():
    """The report is built from a real controller step and parses back to the same numbers."""
    sc = config.load(None)
    from swarm_ctl.config import controller_params, initial_weights

    pose = np.array([[1.0, 0.5, 0.0]])
    w = initial_weights(sc, np.array([1]), pose[:, 2])
    st = controller.init_state(np.array([1]), pose, *w)
    inp = controller.Inputs(pose=pose, nbr_pose=np.array([[[2.0, -1.0, 1.0], [0.0, 1.0, 0.7]]]),
                            nbr_u=np.zeros((1, 2, 2)), nbr_weight=np.ones((1, 2)),
                            nbr_follower=np.array([[False, True]]))  # fmt: skip
    st, out = controller.step(st, inp, controller_params(sc))
    summ = AgentSummary(1, missed_ticks=4, hold_ticks=2)
    msg = json.loads(view_report(2400, 0.1, out, 0, "0:0.000;2:-", 0, summ))
    assert msg["e"] == [float(v) for v in out.e[0]] and msg["d_hat"] == list(
        map(float, out.d_hat[0])
    )
    assert msg["wc_norm"] == float(out.wc_norm[0]) and msg["J_hat"] == float(out.j_hat[0])
    assert msg["ages"] == {"0": 0.0, "2": None} and (msg["missed"], msg["hold"]) == (4, 2)
    assert math.hypot(*msg["e"]) > 0.1, msg["e"]  # premise: a real, non-zero error
    leader = json.loads(view_report(2400, 0.1, None, 0, "", 1, AgentSummary(0)))
    assert "e" not in leader and leader["ages"] == {}


def test_zenoh_feed_receives_states_and_reports_of_a_real_agent_transport():
    """A viewer session dialled at an agent's listener gets its states and view reports; it
    started first, so it also shows that the viewer keeps dialling until the agent is up."""
    sc = config.load(None)
    swarm_id, base = unique_swarm_id(), free_base_port(2)
    m = ViewModel.for_scenario(sc)
    m.swarm_id = swarm_id
    feed = ZenohFeed(m, viewer_config(endpoints=agent_endpoints(base, 1)))
    try:
        with make_transport("zenoh", swarm_id=swarm_id, agent_id=0, in_neighbours=[],
                            base_port=base, agent_ids=[0, 1]) as tr:  # fmt: skip
            assert tr.supports_aux
            put = tr.put_aux

            def publish(k: int) -> None:
                tr.publish(StateMsg(0, 1000 + k, k * 0.005, 0.1 * k, -0.2 * k, 0.5, flags=1))
                put("view", json.dumps({"t_s": k * 0.005, "missed": k, "hold": 0}).encode())

            ks = iter(range(1, 10**6))

            def seen() -> bool:
                publish(next(ks))
                return m.received > 0

            # the feed's subscription reaches the agent only once connected: publish until seen
            assert wait_until(seen, 15.0)
            k = next(ks) - 1
            first = m.received
            for _ in range(20):
                k += 1
                publish(k)

            def caught_up() -> bool:
                if m.missed_at(0)[0] != k:  # view reports are best effort (DROP): say it again
                    put("view", json.dumps({"t_s": k * 0.005, "missed": k, "hold": 0}).encode())
                return m.received >= first + 20 and m.missed_at(0)[0] == k

            assert wait_until(caught_up)
            assert m.latest[0].x == pytest.approx(0.1 * k) and m.latest[0].tick == 1000 + k
            assert m.missed_at(0) == (k, 0) and m.dropped == 0
            # malformed input is dropped and counted, never raised
            block = zenoh.CongestionControl.BLOCK  # each must arrive to be counted
            tr.session.put(f"swarm/{swarm_id}/agent/0/view", b"{not json", congestion_control=block)
            tr.session.put(f"swarm/{swarm_id}/agent/0/state", b"junk", congestion_control=block)
            tr.session.put(f"swarm/{swarm_id}/agent/x/view", b"{}", congestion_control=block)
            assert wait_until(lambda: m.dropped == 3)
            assert m.latest[0].tick == 1000 + k
    finally:
        feed.close()


def test_plant_tail_follows_a_growing_plant_log(tmp_path):
    """Rows appended while the tail runs reach the model (10 Hz of simulated time)."""
    sc = config.load(None)
    m = ViewModel.for_scenario(sc)
    path = tmp_path / "plant.csv"
    from sitl_sim.logs import PlantLog

    m.duration_s = 0.25  # ticks n0 .. n0 + 49; before and after: hover and landing
    n0 = round(sc.swarm.start_s / sc.dt_s)
    log = PlantLog(path)
    tail = PlantTail(m, path, poll_s=0.01)
    try:
        for tick in range(n0 - 10, n0 + 81):
            log.write_rows([(tick, tick * sc.dt_s, v, v + 1, "GUIDED", 1, 0.0, 0.0, 0.0, 2.0,
                             0.5, 0.0, 0.5, 0.0, 0.01 * tick, -v, 0) for v in range(4)])  # fmt: skip
        log.write_rows([(n0 + 81, 0.0, 3, 4, "GUIDED", 1, *[0.0] * 10, 0)])  # a marker row
        assert wait_until(lambda: tail.rows_read == 4 * 91 + 1)  # (read, and ignored)
        assert m.dist[3].data["t"] == pytest.approx([0.0, 0.1, 0.2])
        assert m.dist[3].data["d1"][1] == pytest.approx(0.01 * (n0 + 20))
        assert m.dist[3].data["d2"] == [-3.0] * 3
    finally:
        tail.close()
        log.close()


def test_replay_model_equals_the_trajectory(sim_run):
    m = load_run(sim_run)
    tab = read_trajectory_csv(sim_run / "trajectory.csv")
    assert m.mode == "replay" and m.duration_s == pytest.approx(3.0)
    rows = tab[(tab[:, COL["agent"]] == 2) & (tab[:, COL["step"]] % 20 == 0)]
    f = m.follower[2].data
    assert f["t"] == rows[:, COL["t_s"]].tolist()
    assert f["e_xy"] == np.hypot(rows[:, COL["e_x"]], rows[:, COL["e_y"]]).tolist()
    assert f["d1_hat"] == rows[:, COL["d1_hat"]].tolist()
    assert m.dist[2].data["d2"] == rows[:, COL["d2"]].tolist()
    lead = tab[(tab[:, COL["agent"]] == 0) & (tab[:, COL["step"]] % 10 == 0)]
    assert m.trail[0].data["x"] == lead[:, COL["x"]].tolist()


def test_replay_page_cuts_every_series_at_the_slider(sim_run):
    m = load_run(sim_run)
    page = Page(m)
    Document().add_root(page.layout)
    assert page.slider.end == pytest.approx(m.end_time())
    page.slider.value = 1.0  # what the browser's slider does (on_change runs server-side)
    page.show_until(1.0)
    assert max(page.fol[1].data["t"]) == pytest.approx(1.0) and len(page.fol[1].data["t"]) == 11
    assert len(page.trail[0].data["x"]) == 21
    v = page.vehicles.data
    assert v["id"] == ["0", "1", "2", "3"] and v["t"] == [1.0] * 4
    i = m.trail[3].count_until(1.0) - 1
    assert v["x"][3] == m.trail[3].data["x"][i]
    assert v["angle"][3] == pytest.approx(m.trail[3].data["theta"][i] - math.pi / 2)
    page.show_until(2.5)
    assert len(page.fol[1].data["t"]) == 26 and "2.50 s" in page.status.data["text"][0]


def test_live_page_streams_only_what_is_new_and_waits_for_the_browser():
    sc = config.load(None)
    m = ViewModel.for_scenario(sc)
    page = Page(m)
    Document().add_root(page.layout)
    for k in range(40):
        for a in range(4):
            m.on_state(a, k, k * 0.005, k * 0.01 + a, 0.0, 0.0, 0)
    page.update_live(force=True)  # the first update (the session's start)
    assert len(page.trail[1].data["x"]) == 4 and page.vehicles.data["x"][1] == pytest.approx(1.39)
    for k in range(40, 60):
        m.on_state(1, k, k * 0.005, 5.0, 0.0, 0.0, 0)
    page.update_live()  # the browser has not painted update 1 yet: nothing is sent
    assert len(page.trail[1].data["x"]) == 4 and page.status.data["seq"] == [1]
    page.ack.data = {"seq": [1]}  # what the page's ACK_JS does after painting
    page.update_live()
    assert len(page.trail[1].data["x"]) == 6 and page.trail[1].data["x"][-1] == 5.0
    assert page.status.data["seq"] == [2] and not page.acknowledged()
    assert "0.20 s" in page.status.data["text"][0]  # the slowest agent's newest state (0.195 s)


def test_replay_of_a_non_run_is_a_one_line_error(tmp_path, capsys):
    from swarm_ctl.cli import main

    assert main(["view", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    other = tmp_path / "six"
    simulate_main("six_followers", other, duration_s=0.1, figures=False, progress=False)
    (other / "scenario.toml").unlink(missing_ok=True)  # a run directory without its scenario
    capsys.readouterr()
    assert main(["view", str(other)]) == 2  # taken for the default scenario: a mismatch
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "do not match scenario 'paper'" in err and "--config" in err
    assert load_run(other, "six_followers").n == 6
    assert main(["view", "--view-port", "70000"]) == 2
    err = capsys.readouterr().err
    assert "--view-port = 70000: must be 0 (OS-chosen) .. 65535" in err
    out = tmp_path / "run"
    assert main(["launch", "--view", "--view-port", "-1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--view-port = -1: must be 0 (OS-chosen) .. 65535" in err
    assert not out.exists()  # refused before anything started


def test_zenoh_feed_through_a_router_sees_a_client_agent():
    """Multi-host shape: the agent is a Zenoh client of a router, the viewer dials only the
    router (``swarm-ctl view --connect tcp/<router>``) and still gets the agent's data."""
    import zenoh

    from transports.router import router_config
    from transports.zenoh_transport import load_config

    sc = config.load(None)
    swarm_id, port = unique_swarm_id(), free_base_port(1)
    endpoint = f"tcp/127.0.0.1:{port}"
    m = ViewModel.for_scenario(sc)
    m.swarm_id = swarm_id
    repo = Path(__file__).resolve().parents[2]
    with zenoh.open(router_config([endpoint])):
        conf = load_config(repo / "configs" / "zenoh" / "client.json5")
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        feed = ZenohFeed(m, viewer_config(endpoints=[endpoint]))
        try:
            with make_transport("zenoh", swarm_id=swarm_id, agent_id=2, in_neighbours=[3],
                                config=conf) as tr:  # fmt: skip
                assert tr.session.info.peers_zid() == []  # a client: only the router

                def seen() -> bool:
                    tr.publish(StateMsg(2, 77, 0.5, 1.0, 2.0, 0.25))
                    return 2 in m.latest

                assert wait_until(seen, 15.0)
                assert (m.latest[2].x, m.latest[2].y, m.latest[2].tick) == (1.0, 2.0, 77)
        finally:
            feed.close()


def test_replay_reads_edge_ages_missed_and_holding_ticks_from_agent_logs(tmp_path):
    """A launched run's agent logs (written by the agent's own row format) give the replay its
    edge states, missed ticks (gaps in k) and holding ticks."""
    import shutil

    from swarm_ctl.agent import AGENT_LOG_COLUMNS, AGENT_LOG_FMT, log_row
    from swarm_ctl.logio import CsvLog
    from transports import Flags

    run = tmp_path / "run"
    simulate_main(None, run, duration_s=1.0, figures=False, progress=False)
    shutil.copy(Path(config.resolve(None)), run / "scenario.toml")
    sc = config.load(run / "scenario.toml")
    lim = sc.swarm.max_neighbour_age_s
    n0 = round(sc.swarm.start_s / sc.dt_s)
    with CsvLog(run / "agent1.csv", AGENT_LOG_COLUMNS, fmt=AGENT_LOG_FMT) as log:
        for k in [*range(0, 50), *range(53, 200)]:  # ticks 50..52 missed
            holding = 100 <= k < 110
            ages = f"0:0.000;2:{'-' if holding else f'{0.6 * lim:.3f}'}"
            row = log_row(n0 + k, k, k * sc.dt_s, (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0),
                             None, 0, int(holding), 0.0, 0.001,
                             int(Flags.HOLDING) if holding else 0, ages, (0.0, 0.0),
                             0)  # fmt: skip
            log.row(row)
    m = load_run(run)
    assert m.missed_at(1) == (3, 10)
    assert m.missed_at(1, 0.2) == (0, 0) and m.missed_at(1, 0.3) == (3, 0)
    assert m.edge_status(0.4) == {(0, 1): "ok", (2, 1): "stale", (3, 2): "unknown",
                                  (1, 3): "unknown"}  # fmt: skip
    assert m.edge_status(0.5)[(2, 1)] == "missing"  # k = 100: holding, 2 never heard
    assert m.edge_status(0.6)[(2, 1)] == "stale"


def test_live_page_paces_the_time_series_by_the_browser_round_trip():
    """The plane goes out with every update; the time series at most every 0.2 s and every
    3 browser round trips (a slow browser gets the plane first)."""
    from swarm_ctl.view import page as page_mod

    sc = config.load(None)
    m = ViewModel.for_scenario(sc)
    now = [100.0]
    page = Page(m, clock=lambda: now[0])
    Document().add_root(page.layout)
    base = {"e": [0.3, 0.4, 0.1], "d_hat": [1.0, 2.0], "wc_norm": 1.0, "wa_norm": 2.0, "J_hat": 3.0}
    k = 0

    def fly(ticks: int) -> None:
        nonlocal k
        for _ in range(ticks):
            m.on_state(1, k, k * 0.005, k * 0.01, 0.0, 0.0, 0)
            if k % 20 == 0:
                m.on_aux(1, {"t_s": k * 0.005, **base, "ages": {}})
            k += 1

    def painted(after_s: float) -> None:  # the browser's acknowledgement, after_s later
        now[0] += after_s
        page.ack.data = {"seq": [page.seq]}

    fly(40)
    page.update_live(force=True)
    assert len(page.fol[1].data["t"]) == 2 and len(page.trail[1].data["t"]) == 4
    painted(0.02)
    fly(40)
    now[0] += 0.08
    page.update_live()  # 0.1 s after the series: the plane only
    assert len(page.trail[1].data["t"]) == 8 and len(page.fol[1].data["t"]) == 2
    painted(0.02)
    now[0] += 0.0799
    page.update_live()  # 0.1999 s (a jittery 2nd period): the series too
    assert len(page.fol[1].data["t"]) == 4
    painted(0.5)  # a slow browser: 0.5 s round trip
    fly(40)
    now[0] += 0.1
    page.update_live()
    assert len(page.fol[1].data["t"]) == 4  # 0.6 s < 3 × 0.5 s
    painted(0.5)
    now[0] += 0.1
    page.update_live()
    assert len(page.fol[1].data["t"]) == 4  # 1.2 s
    painted(0.5)
    page.update_live()  # 1.7 s ≥ 3 round trips of 0.5 s (less the slack)
    assert len(page.fol[1].data["t"]) == 6
    assert page_mod.SERIES_MIN_S == 0.2 and page_mod.SERIES_PAINTS == 3


def test_the_live_view_finds_an_instance_on_the_ports_launch_gave_it(tmp_path):
    """``view --instance N`` moves the ports as ``launch --instance N`` did: 100 per instance for
    a narrow swarm, 1000 for a wide one (41 vehicles); a run directory already holds the
    ports its run flew on, so an offset beside it is a mistake named in one line."""
    import tomllib

    from swarm_ctl import config
    from swarm_ctl.launch import scenario_data
    from swarm_ctl.view import live_scenario

    base = config.load("paper").swarm
    assert live_scenario("paper", None, instance=2).swarm.zenoh_base_port == (
        base.zenoh_base_port + 200
    )
    wide = tmp_path / "wide.toml"
    wide.write_text(config.dump_toml(scenario_data(config.resolve("paper"), count=40)[1]))
    flat = config.parse(tomllib.loads(wide.read_text())).swarm
    seen = live_scenario(wide, None, instance=2).swarm
    launched = config.parse(scenario_data(config.resolve("paper"), count=40, instance=2)[1])
    assert seen == launched.swarm and seen.api_port_base == flat.api_port_base + 2000
    with pytest.raises(config.ConfigError, match=r"--run-dir .* with --port-offset/--instance"):
        live_scenario(None, tmp_path, instance=1)
