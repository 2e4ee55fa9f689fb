"""The agent's loop in one process: the real ``Agent`` per vehicle in threads, each flying its
vehicle of one in-process SITL core (``tests/sim_world.py``) and talking to its neighbours over
the in-memory transport (the Zenoh codec's bytes). No sockets, no subprocesses.

Parity with the reference simulation, holding with no neighbour left (wind still compensated),
neighbour data past the age limit counted as missing, and recovery from a vehicle that went
silent mid-flight.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from sim_world import SimWorld

from sitl_sim.config import load_config
from swarm_ctl import agent as agent_mod
from swarm_ctl import config, sim
from swarm_ctl.agent import Agent, AgentSummary, Tuning, recovery
from swarm_ctl.core import controller
from swarm_ctl.launch import merge, sitl_config
from swarm_ctl.logio import read_csv
from swarm_ctl.vehicle_link import MavlinkVehicleLink, VehicleLink, agent_source_system
from transports import Flags, MemoryBus, MemoryTransport, make_transport

pytestmark = pytest.mark.timeout(60)

# in-process the setup is quick: a 1 m climb (0.4 s) well before a 2 s common start. The
# setup clock runs at 2.5x real time, so the agents have 0.8 s of wall time to set up before
# the start barrier holds the clock (a vehicle still climbing then can never finish: the
# launcher's setup_pace). PX4's setup takes 0.12-0.21 s here with a test run beside; at 10x (0.2 s)
# full run 17 of 2026-12-23 froze two agents below their altitude.
FAST = {"vehicle": {"altitude_m": 1.0}, "swarm": {"start_s": 2.0, "setup_speed_factor": 2.5}}


# The paper has three followers, fewer than an agent process batches
# (agent.BATCH_MIN_FOLLOWERS): these tests fly two or three in one thread as one batch.
TUNING = Tuning(batch_min_followers=2)


def raw_paper() -> dict:
    with open(config.resolve("paper"), "rb") as fh:
        return tomllib.load(fh)


def scenario(tmp_path: Path, duration_s: float, **over) -> config.Scenario:
    data = config.merge(config.merge(FAST, over), {"timing": {"duration_s": duration_s}})
    base = raw_paper()
    path = tmp_path / "scenario.toml"
    path.write_text(config.dump_toml(config.merge(base, data)))
    return config.load(path)


# the earliest lock-step common start these tests may ask for: FAST's climb (0.4 s of simulated
# time) done with margin while the setup clock runs at 2.5x. Earlier, a loaded machine's agent
# can still be climbing when the clock reaches the start barrier, which then holds the clock
# its climb needs (full run 136: the flight never ended). Real time has no barrier.
MIN_LOCKSTEP_START_S = 2.0


def world_for(sc: config.Scenario, tmp_path: Path, realtime: bool = False, **sitl) -> SimWorld:
    if not realtime and sc.swarm.start_s < MIN_LOCKSTEP_START_S:
        raise ValueError(
            f"swarm.start_s = {sc.swarm.start_s} s: a lock-step test starts at "
            f">= {MIN_LOCKSTEP_START_S} s (MIN_LOCKSTEP_START_S says why)"
        )
    doc = sitl_config(sc, tmp_path / "sitl", realtime)
    doc["sitl"].update(sitl)
    path = tmp_path / "sitl.toml"
    path.write_text(config.dump_toml(doc))
    return SimWorld(load_config(path))


def counting_step(tuning: Tuning = TUNING) -> tuple[list[int], Tuning]:
    """``tuning`` with a stepper that records the batch size of every ``controller.step``
    call the agents make."""
    sizes: list[int] = []

    def counted(st, inp, p):
        sizes.append(st.agent_id.shape[0])
        return controller.step(st, inp, p)

    return sizes, dataclasses.replace(tuning, step=counted)


def fly(
    sc: config.Scenario,
    tmp_path: Path,
    world: SimWorld,
    *,
    skip: tuple[int, ...] = (),
    wrap=None,
    realtime: bool = False,
    groups: list[list[int]] | None = None,
    tuning: Tuning = TUNING,
    link_cls: dict[int, type[MavlinkVehicleLink]] | None = None,
) -> dict[int, AgentSummary]:
    """Run every agent not in ``skip`` in a thread until its run ends; returns summaries.
    An agent in ``skip`` never flies: its transport is alive through the setup and closes
    once the clock has passed the common start (seen alive, then gone). ``groups``: agents
    flown together by one thread (``swarm_ctl.agent.fly``, as one process flies them).
    ``link_cls``: per agent, the link class of its vehicle (a fake that misbehaves)."""
    bus = MemoryBus()
    nbrs = {i: [j for j, _ in sc.graph.in_neighbours(i)] if i else [] for i in range(sc.n + 1)}
    summaries: dict[int, AgentSummary] = {}
    errors: list[BaseException] = []
    threads, closers = [], []
    agents: dict[int, Agent] = {}
    transports = {i: MemoryTransport(bus, i, nbrs[i]) for i in range(sc.n + 1)}
    start = round(sc.swarm.start_s / sc.dt_s)
    chained = world.on_tick

    def on_tick(core) -> None:
        if core.tick > start:
            for i in skip:
                transports[i].close()
        if chained is not None:
            chained(core)

    world.on_tick = on_tick
    with world:
        for i in range(sc.n + 1):
            if i in skip:
                continue
            cls = (link_cls or {}).get(i, MavlinkVehicleLink)
            link = world.link(i, cls, target_system=i + 1, source_system=agent_source_system(i))
            assert isinstance(link, VehicleLink)
            tr = transports[i] if wrap is None else wrap(i, transports[i])
            closers += [link.close, tr.close]
            agents[i] = Agent(sc, i, link, tr, realtime=realtime, log_dir=tmp_path,
                              tuning=tuning)  # fmt: skip
        for group in groups or [[i] for i in sorted(agents)]:

            def run(group=group) -> None:
                try:
                    flown = agent_mod.fly([agents[i] for i in group])
                    summaries.update(zip(group, flown, strict=True))
                except BaseException as exc:
                    errors.append(exc)

            threads.append(threading.Thread(target=run, name=f"agents{group}"))
        for t in threads:
            t.start()
        for t in threads:
            t.join(45.0)
        for close in closers:
            close()
        assert world.error is None, world.error
    assert not errors, errors
    assert not any(t.is_alive() for t in threads)
    return summaries


@pytest.mark.parametrize("groups", [[[0, 1], [2, 3]], [[0, 1, 2, 3]]], ids=["2+2", "all"])
def test_agents_flown_together_by_one_thread_equal_the_reference_simulation(tmp_path, groups):
    """K agents in one thread (``--agents-per-process``): the followers stepped as one batch,
    every tick phase by phase over the agents; the flight is the reference's, bit for bit."""
    sc = scenario(tmp_path, 0.5, controller={"preset": "corrected"})
    sizes, tuning = counting_step()
    summaries = fly(sc, tmp_path, world_for(sc, tmp_path), groups=groups, tuning=tuning)
    # every tick one call per group: its followers as one batch
    followers = sorted(len([i for i in g if i > 0]) for g in groups)
    assert sorted(set(sizes)) == sorted(set(followers))
    assert len(sizes) == sc.steps * len(groups)
    assert all(s.steps == sc.steps and s.missed_ticks == 0 for s in summaries.values())
    assert {s.agents_in_process for s in summaries.values()} == {len(g) for g in groups}
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    np.testing.assert_array_equal(got.pose, ref.pose)
    np.testing.assert_array_equal(got.d_hat, ref.d_hat)
    np.testing.assert_array_equal(got.wa_norm, ref.wa_norm)
    assert np.abs(got.pose[-1, 0, 1:, :2] - got.pose[0, 0, 1:, :2]).max() > 0.3  # it flew


def test_a_few_followers_in_one_thread_are_stepped_one_by_one(tmp_path):
    """Below agent.BATCH_MIN_FOLLOWERS followers a process steps each alone (step_one is
    cheaper than one numpy batch for so few): the paper's three followers in one thread take
    one call each per tick, and fly the reference's flight bit for bit."""
    assert agent_mod.BATCH_MIN_FOLLOWERS == 4  # the default, which these three are below
    sc = scenario(tmp_path, 0.5, controller={"preset": "corrected"})
    sizes, tuning = counting_step(Tuning())
    fly(sc, tmp_path, world_for(sc, tmp_path), groups=[[0, 1, 2, 3]], tuning=tuning)
    assert set(sizes) == {1} and len(sizes) == sc.steps * sc.n
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    np.testing.assert_array_equal(got.pose, ref.pose)
    np.testing.assert_array_equal(got.d_hat, ref.d_hat)


def test_reported_setpoints_in_lockstep_change_nothing(tmp_path):
    """swarm.observer_command = "reported" in lock-step (agents 1-3 in one thread, one batch):
    every step's report renders the command sent for it, taken at its exact value, so the
    flight is still the reference's bit for bit; and every step had its report."""
    sc = scenario(tmp_path, 0.5, controller={"preset": "corrected"},
                  swarm={"observer_command": "reported"})  # fmt: skip
    summaries = fly(sc, tmp_path, world_for(sc, tmp_path), groups=[[0], [1, 2, 3]])
    for i in (1, 2, 3):
        s = summaries[i]
        assert s.observer_reported and s.steps == sc.steps
        assert (s.flown_amended, s.skipped_observed, s.flown_unreported) == (0, 0, 0), s
    assert not summaries[0].observer_reported  # the leader has no observer
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    np.testing.assert_array_equal(got.pose, ref.pose)
    np.testing.assert_array_equal(got.d_hat, ref.d_hat)


class LateLink(MavlinkVehicleLink):
    """A link late by 12 ms (2.4 ticks) before every 4th setpoint it sends."""

    sent = 0

    def send_velocity(self, v_m_s: float, w_rad_s: float, time_boot_ms: int) -> None:
        self.sent += 1
        if self.sent % 4 == 0:
            time.sleep(0.012)
        super().send_velocity(v_m_s, w_rad_s, time_boot_ms)


@pytest.mark.parametrize("groups", [None, [[0, 1], [2, 3]]], ids=["alone", "2+2"])
def test_a_late_agent_observes_what_its_vehicle_flew(tmp_path, groups):
    """Real time, agent 2 (follower 2) late before every 4th setpoint by 12 ms (2.4 ticks):
    its vehicle flies an older command through the gap and the agent skips samples. With
    swarm.observer_command "auto" (reported in real time) its observer is amended to the
    commands the autopilot reports and observes the skipped samples, and d̂ tracks the wind
    applied to its vehicle: RMS error ≤ 0.12 m/s. With the commands sent instead
    (observer_command "sent") this test fails: 0.80 m/s in one run, 0.27-1.4 in others
    (0.03-0.06 reported; docs/observer-command.md)."""
    sc = scenario(tmp_path, 4.0, swarm={"start_s": 1.0})
    summaries = fly(sc, tmp_path, world_for(sc, tmp_path, realtime=True), realtime=True,
                    groups=groups, link_cls={2: LateLink})  # fmt: skip
    s2 = summaries[2]
    assert s2.observer_reported
    # premise: it was late, and what it skipped it observed (all, unless a stall outlasted
    # the 64 samples the link remembers)
    assert s2.missed_ticks > 100, s2
    assert 0.9 * s2.missed_ticks <= s2.skipped_observed <= s2.missed_ticks, s2
    assert s2.flown_amended > 50 and s2.flown_unreported < 20, s2
    assert 0 < s2.gaps_not_learned <= s2.missed_ticks, s2  # nothing learned across a gap
    res = merge(sc, tmp_path)
    err = res.d_hat[200:, 0, 1, 0] - res.d[200:, 0, 2, 0]  # d̂₁ of follower 2, vehicle 3's d₁
    err = err[np.isfinite(err)]  # missed ticks are not recorded
    # premise: samples enough for an RMS (a starved CPU records fewer of the 600 ticks: 115
    # and 140 at load 14 on 2 cores), and the wind blew
    assert len(err) >= 100 and np.abs(res.d[200:, 0, 2, 0]).max() > 1.0
    rms = float(np.sqrt(np.mean(err**2)))
    print(f"\n[observer] late agent 2, reported commands: d_hat RMS error {rms:.3f} m/s")
    assert rms <= 0.12, rms


class SlowHandOver(MavlinkVehicleLink):
    """A vehicle that takes 150 ms longer to hand over to velocity control."""

    def begin_velocity_control(self) -> None:
        time.sleep(0.15)
        super().begin_velocity_control()


def test_agents_of_one_thread_begin_real_time_on_their_newest_sample(tmp_path):
    """Real time, four agents in one thread (one process), agent 3's preparation 150 ms
    slower than the others' (its vehicle's hand-over, after its start sample): the loop
    begins once all are prepared, and each agent flies its newest sample then, not the stale
    one it took at the start (which would put its first tick 150 ms = 30 ticks behind and
    cost it ticks while it caught up)."""
    sc = scenario(tmp_path, 1.0, swarm={"start_s": 1.0})
    fly(sc, tmp_path, world_for(sc, tmp_path, realtime=True), realtime=True,
        groups=[[0, 1, 2, 3]], link_cls={3: SlowHandOver})  # fmt: skip
    for i in range(4):
        cols, rows = read_csv(tmp_path / f"agent{i}.csv")
        c = {name: j for j, name in enumerate(cols)}
        k0, lat0 = int(rows[0, c["k"]]), float(rows[0, c["latency_s"]])
        # the stale start sample would be >= 150 ms old at the first tick
        assert lat0 < 0.075, f"agent {i}: first tick k = {k0} flown {lat0 * 1e3:.1f} ms late"
        assert k0 >= 20, f"agent {i}: began at k = {k0}, a sample older than its preparation"


def test_inprocess_lockstep_swarm_equals_the_reference_simulation(tmp_path):
    sc = scenario(tmp_path, 0.5)
    summaries = fly(sc, tmp_path, world_for(sc, tmp_path))
    assert all(s.steps == sc.steps and s.missed_ticks == 0 for s in summaries.values())
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert np.isfinite(got.pose).all()
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
    assert np.max(np.abs(got.d_hat - ref.d_hat)) <= 1e-6
    # premise: the swarm moved and the wind was on
    assert np.abs(got.pose[-1, 0, 1:, :2] - got.pose[0, 0, 1:, :2]).max() > 0.3
    assert np.abs(got.d[:, 0, 1:]).max() > 1.0
    # an interrupted run is cut at the last tick every agent logged, the leader too: a
    # follower's tick after its neighbour stopped used that neighbour's older state
    log0 = tmp_path / "agent0.csv"
    lines = log0.read_text().splitlines(keepends=True)
    keep = 40  # the leader stopped after its tick k = 39
    k_col = lines[0].split(",").index("k")
    log0.write_text(
        "".join([lines[0], *(ln for ln in lines[1:] if int(ln.split(",")[k_col]) < keep)])
    )
    cut = merge(sc, tmp_path, interrupted=True)
    assert cut.pose.shape[0] == keep
    assert np.array_equal(cut.pose, got.pose[:keep])


def test_follower_without_neighbours_holds_and_still_compensates_the_wind(tmp_path):
    """Agent 2's only in-neighbour (agent 3) is gone at the start: agent 2 holds every tick
    (nominal command 0, applied −d̂); agent 1, who hears the leader, flies on."""
    sc = scenario(tmp_path, 1.0, swarm={"neighbour_wait_s": 0.05})
    assert [j for j, _ in sc.graph.in_neighbours(2)] == [3]  # premise of the paper's graph
    world = world_for(sc, tmp_path, start_barrier_timeout_s=0.5)  # vehicle 4 has no agent
    summaries = fly(sc, tmp_path, world, skip=(3,))
    s2 = summaries[2]
    assert s2.steps == sc.steps and s2.hold_ticks == sc.steps
    cols, rows = read_csv(tmp_path / "agent2.csv")
    c = {name: i for i, name in enumerate(cols)}
    assert (rows[:, c["flags"]].astype(int) & int(Flags.HOLDING)).all()
    assert (rows[:, c["v_nom"]] == 0).all() and (rows[:, c["w_nom"]] == 0).all()
    # the core holds like any command: u = −d̂, rounded to the float32 the wire carries
    f32 = lambda x: x.astype(np.float32).astype(np.float64)  # noqa: E731
    assert np.array_equal(rows[:, c["v"]], f32(-rows[:, c["d1_hat"]]))
    assert np.array_equal(rows[:, c["w"]], f32(-rows[:, c["d2_hat"]]))
    assert np.abs(rows[-1, [c["d1_hat"], c["d2_hat"]]]).max() > 0.1  # the estimate is not 0
    assert (rows[:, c["n_missing"]] == 1).all()
    # negative control: agent 1 still hears the leader and does not hold
    assert summaries[1].hold_ticks == 0 and summaries[1].steps == sc.steps


def test_neighbour_data_past_the_age_limit_is_missing(tmp_path):
    """Real time: agent 3's only in-neighbour's states reach it 1 s late (wall) with a 0.1 s
    age limit, so it counts the neighbour missing and holds on every tick; agent 1, whose
    neighbours are on time, mostly uses them (generous bounds: threads of one busy process)."""
    sc = scenario(tmp_path, 2.0, swarm={"max_neighbour_age_s": 0.1, "start_s": 1.0})

    def wrap(i, tr):
        if i != 1:
            return tr
        return make_transport("degraded", inner=tr, loss_prob=0.0, delay_s=1.0, seed=1)

    world = world_for(sc, tmp_path, realtime=True)
    summaries = fly(sc, tmp_path, world, wrap=wrap, realtime=True)
    cols, rows = read_csv(tmp_path / "agent3.csv")
    c = {name: i for i, name in enumerate(cols)}
    missing = rows[:, c["n_missing"]] == 1
    held = (rows[:, c["flags"]].astype(int) & int(Flags.HOLDING)) != 0
    assert missing.all() and held.all(), (missing.mean(), held.mean())
    assert summaries[3].hold_ticks == len(rows), (summaries[3], len(rows))
    heard = rows[rows[:, c["max_nbr_age_s"]] > 0, c["max_nbr_age_s"]]
    assert len(heard) and (heard >= 0.1).all()  # what it heard was older than the limit
    cols1, rows1 = read_csv(tmp_path / "agent1.csv")
    assert (rows1[:, cols1.index("n_missing")] > 0).mean() < 0.5  # negative control


def test_a_follower_waiting_for_a_late_neighbour_reports_the_wait(tmp_path):
    """Lock-step: agent 1's states reach the others 20 ms (wall) after it publishes them.
    Agent 3, whose one in-neighbour is 1, waits nearly that long on every tick and says so in
    its summary (``nbr_wait_p50_s``); agents 1 and 2, whose in-neighbours are on time, wait
    far less. The wait is part of the control latency."""
    # the helper's 2-s start: with 0.5 s a climb still under way on a loaded machine met the
    # start barrier, which then held the clock it needed (a full run with two hogs timed out)
    sc = scenario(tmp_path, 0.5)
    assert [j for j, _ in sc.graph.in_neighbours(3)] == [1]  # premise: the paper's graph

    def wrap(i, tr):
        if i != 1:
            return tr
        return make_transport("degraded", inner=tr, loss_prob=0.0, delay_s=0.02, seed=1)

    summaries = fly(sc, tmp_path, world_for(sc, tmp_path), wrap=wrap)
    s1, s2, s3 = (summaries[i] for i in (1, 2, 3))
    assert s3.nbr_wait_p50_s >= 0.012, s3  # 20 ms, less what passed before it began to wait
    assert s1.nbr_wait_p50_s < s3.nbr_wait_p50_s / 2 and s2.nbr_wait_p50_s < s3.nbr_wait_p50_s / 2
    assert s3.nbr_wait_p50_s <= s3.latency_p50_s and s3.nbr_wait_p99_s <= s3.latency_p99_s
    assert s3.missing_neighbour_ticks == 0  # late, never missing: the tick waits for it
    assert np.isnan(summaries[0].nbr_wait_p50_s)  # the leader waits for nobody


def mute(world: SimWorld, sc: config.Scenario, index: int, seconds: float) -> list[float]:
    """Vehicle ``index``'s link silent (both ways) from 100 ticks after the common start for
    ``seconds`` of wall time; returns the list the wall time it went silent is appended to."""
    start = round(sc.swarm.start_s / sc.dt_s)
    muted_at: list[float] = []

    def on_tick(core) -> None:
        wire = world.wires[index]
        if core.tick == start + 100:
            wire.muted = True
            wire.inbox.clear()
            muted_at.append(time.monotonic())
        elif wire.muted and time.monotonic() - muted_at[0] > seconds:
            wire.muted = False

    world.on_tick = on_tick
    return muted_at


@pytest.mark.parametrize("groups", [None, [[0, 1], [2, 3]]], ids=["alone", "2+2"])
def test_agent_recovers_from_a_silent_vehicle(tmp_path, groups):
    """Vehicle 3's link goes silent mid-flight until its agent (2) has timed out: agent 2
    waits for the vehicle's heartbeat, sets it up again and flies to the end; the others fly
    through without reconnecting. Agent 2 flown with agent 3 by one thread: it leaves their
    batch (its observer restarts), and agent 3 waits for it only until its sample times out,
    then flies on while agent 2 is recovered beside the loop."""
    sc = scenario(
        tmp_path,
        # the clock runs on while agent 2 reconnects and sets up (the others fly, its
        # process-mate too in "2+2"): it comes back at
        # t = 3.0 s (alone) or 3.25 s (2+2) on an idle machine, at 3.505 s in full run 72 of
        # 2026-12-24 (load 3-9), past the end of a 1.5 s run (3.5 s): 1 s of margin
        2.5,
        # the silence that counts as a timeout (wall s) must be longer than any agent thread
        # can be kept off the CPU on a loaded machine, or a healthy agent reconnects too
        swarm={"sample_timeout_s": 1.5, "neighbour_wait_s": 0.05, "setup_timeout_s": 20.0},
    )
    world = world_for(sc, tmp_path, lockstep_timeout_s=0.05)
    mute(world, sc, 2, 2 * sc.swarm.sample_timeout_s)
    summaries = fly(sc, tmp_path, world, groups=groups)
    s2 = summaries[2]
    assert s2.sample_timeouts >= 1 and s2.reconnects == 1
    cols, rows = read_csv(tmp_path / "agent2.csv")
    c = {name: i for i, name in enumerate(cols)}
    assert set(rows[:, c["epoch"]].astype(int)) == {0, 1}
    assert (rows[:, c["epoch"]] == 1).sum() >= 100  # flew on after the gap (≥ 0.5 s) ...
    assert rows[-1, c["k"]] == sc.steps - 1  # ... to the end
    assert all(summaries[i].reconnects == 0 for i in (0, 1, 3))
    # agent 3 flew while agent 2 was away, also as its process-mate ("2+2": agent 2's
    # recovery runs beside the loop; before, the mate waited through it and flew 0 ticks of
    # agent 2's gap; 47 of its 101 ticks here with a test run beside)
    k2 = rows[:, c["k"]]
    g = int(np.argmax(np.diff(k2)))
    cols3, rows3 = read_csv(tmp_path / "agent3.csv")
    k3 = rows3[:, cols3.index("k")]
    assert ((k3 > k2[g]) & (k3 < k2[g + 1])).sum() >= 10, (k2[g], k2[g + 1])


@pytest.mark.parametrize("late_s", [agent_mod.LATE_SAMPLE_S, 100.0], ids=["aside", "waited"])
def test_real_time_mates_fly_on_while_one_vehicle_is_late(tmp_path, late_s):
    """Real time, four agents in one thread: vehicle 3 (agent 2) goes silent for 0.5 s, less
    than swarm.sample_timeout_s. Its agent waits beside the loop and flies on when the vehicle
    is back (no reconnect); its mates fly through the silence but its first LATE_SAMPLE_S.
    Negative control ("waited", the loop waiting for it as long as for a timeout): the mates
    fly none of it."""
    sc = scenario(tmp_path, 2.5, swarm={"start_s": 1.0, "sample_timeout_s": 1.5,
                                        "neighbour_wait_s": 0.02})  # fmt: skip
    world = world_for(sc, tmp_path, realtime=True)
    muted_at = mute(world, sc, 2, 0.5)
    summaries = fly(sc, tmp_path, world, realtime=True, groups=[[0, 1, 2, 3]],
                    tuning=dataclasses.replace(TUNING, late_sample_s=late_s))  # fmt: skip
    s2 = summaries[2]
    assert muted_at and s2.missed_ticks >= 80, s2  # premise: its vehicle was silent
    assert s2.sample_timeouts == 0 and s2.reconnects == 0, s2
    assert (s2.late_samples >= 1) if late_s < 1.0 else (s2.late_samples == 0), s2
    cols, rows = read_csv(tmp_path / "agent2.csv")
    assert rows[-1, cols.index("k")] >= sc.steps - 10  # flew on to the end
    # the ticks agents 1 and 3 (its mates) flew inside agent 2's gap
    k2 = rows[:, cols.index("k")]
    g = int(np.argmax(np.diff(k2)))
    lo, hi = k2[g], k2[g + 1]
    assert hi - lo >= 80, (lo, hi)  # premise: the silence, in ticks
    for i in (1, 3):
        cols_i, rows_i = read_csv(tmp_path / f"agent{i}.csv")
        k = rows_i[:, cols_i.index("k")]
        inside = (k > lo) & (k < hi)
        flown = int(inside.sum())
        if late_s < 1.0:  # all but the first LATE_SAMPLE_S (10 ticks), at the mate's own pace:
            # on a starved CPU a real-time agent misses ticks everywhere, so the gap is judged
            # against the share of ticks this mate flew outside it
            span_out = float(k.max() - k.min() + 1) - (hi - lo - 1)
            pace = float((~inside).sum()) / span_out
            assert flown >= 0.4 * pace * (hi - lo), (i, flown, lo, hi, pace)
        else:
            assert flown <= 5, (i, flown, lo, hi)


def test_setup_pace_and_retries_scale_with_the_fleet(tmp_path):
    """Beyond 8 vehicles the launcher slows the SITL's setup clock in proportion, and the
    agents' command re-sends grow with the fleet (a fleet sets up at once on few cores)."""
    from swarm_ctl.agent import setup_retries
    from swarm_ctl.launch import setup_pace

    sc = scenario(tmp_path, 1.0)  # 4 vehicles
    assert setup_pace(sc) == sc.swarm.setup_speed_factor
    followers = [{"id": i, "initial": [float(-i), 0.0, 0.0]} for i in range(1, 16)]
    edges = [[i, i - 1, 1.0] for i in range(2, 16)]
    big = config.parse(
        config.merge(
            tomllib.loads(config.dump_toml(raw_paper())),
            {"followers": followers, "graph": {"edges": edges, "pins": [[1, 1.0]]}},
        )
    )
    assert setup_pace(big) == big.swarm.setup_speed_factor / 2  # 16 vehicles
    assert setup_retries(4) == 3 and setup_retries(16) == 9 and setup_retries(32) == 17


def _gcs_set_mode(core, index: int, mode: str) -> None:
    """An operator's DO_SET_MODE to vehicle ``index`` on the GCS link (QGroundControl's ids)."""
    from swarm_ctl.mavlink_util import ARDUCOPTER_MODES, PX4_MODES, M

    v = core.vehicles[index]
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
    if mode in PX4_MODES:
        main, sub = PX4_MODES[mode]
    else:
        main, sub = ARDUCOPTER_MODES[mode], 0
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = mav.command_long_encode(
        v.sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, base, main, sub, 0, 0, 0, 0
    ).pack(mav)
    core.handle_gcs(frame)


def observer_error(sc, out: Path, k0: int, k1: int) -> tuple[float, float]:
    """Agent 2's INESO error over k in [k0, k1): RMS of d̂₁ − d₁ (m/s) and the largest |d₁|,
    d₁ the wind the SITL applied to vehicle 3 (its plant log)."""
    res = merge(sc, out)
    err = res.d_hat[k0:k1, 0, 1, 0] - res.d[k0:k1, 0, 2, 0]
    return float(np.sqrt(np.mean(err**2))), float(np.abs(res.d[k0:k1, 0, 2, 0]).max())


# per autopilot: the operator's hover mode and the velocity-control mode to give back
OPERATOR_MODES = {"px4": ("AUTO.LOITER", "OFFBOARD"), "ardupilot": ("LOITER", "GUIDED")}


class BlindLink(MavlinkVehicleLink):
    """A link that never reports the vehicle out of velocity control."""

    def control_lost(self) -> str | None:
        return None


def _operator_takes_vehicle_3(tmp_path, personality: str, *, detect: bool, groups=None):
    """Fly the paper's swarm; an operator switches vehicle 3 (agent 2) to its hover mode at
    k = 100 and back to velocity control at k = 300. ``detect=False`` disables the agent's
    check (every vehicle's link blind to it)."""
    sc = scenario(tmp_path, 2.5, vehicle={"personality": personality})
    start = round(sc.swarm.start_s / sc.dt_s)
    world = world_for(sc, tmp_path)
    hover, control = OPERATOR_MODES[personality]
    modes: dict[int, str] = {}

    def on_tick(core) -> None:
        if core.tick == start + 100:
            _gcs_set_mode(core, 2, hover)
        elif core.tick == start + 300:
            _gcs_set_mode(core, 2, control)
        modes[core.tick - start] = core.vehicles[2].mode

    world.on_tick = on_tick
    blind = {} if detect else dict.fromkeys(range(sc.n + 1), BlindLink)
    summaries = fly(sc, tmp_path, world, groups=groups, link_cls=blind)
    assert modes[150] == hover and modes[350] == control  # premise: the SITL obeyed
    cols, rows = read_csv(tmp_path / "agent2.csv")
    return sc, summaries, {name: i for i, name in enumerate(cols)}, rows


@pytest.mark.parametrize(("personality", "groups"), [
    ("px4", None), ("ardupilot", None), ("ardupilot", [[0, 1, 2, 3]])
], ids=["px4", "ardupilot", "ardupilot-together"])  # fmt: skip
def test_vehicle_taken_out_of_velocity_control_freezes_the_agent_and_it_resumes(
    tmp_path, personality, groups
):
    """An operator (or a failsafe) switches vehicle 3 to its hover mode mid-flight and later back
    to OFFBOARD (PX4) / GUIDED (ArduPilot). While the vehicle flies its own mode the agent does not observe or learn (the
    command is not flown), sends zero setpoints (PX4 needs the stream to re-enter OFFBOARD),
    flags its state so that its out-neighbours do not follow a hovering vehicle, and on the
    way back restarts its observer and flies on with the weights it had."""
    sc, summaries, c, rows = _operator_takes_vehicle_3(tmp_path, personality, detect=True,
                                                       groups=groups)  # fmt: skip
    k = rows[:, c["k"]].astype(int)
    out = (rows[:, c["flags"]].astype(int) & int(Flags.NO_CONTROL)) != 0
    assert rows[-1, c["k"]] == sc.steps - 1 and summaries[2].uncontrolled_ticks == out.sum()
    # flagged from the first heartbeat after the switch (4 Hz: <= 50 ticks) until the first
    # after the return; one contiguous stretch inside the operator's window
    ko = k[out]
    assert 100 <= ko.min() <= 160 and 299 <= ko.max() <= 360, (ko.min(), ko.max())
    assert len(ko) == ko.max() - ko.min() + 1
    assert (rows[out, c["v"]] == 0).all() and (rows[out, c["w"]] == 0).all()
    assert np.isnan(rows[out, c["d1_hat"]]).all()  # no estimate while not flying
    # the learner is frozen: the weights after the return are those before it (one step on)
    before, after = np.flatnonzero(k == ko.min() - 1)[0], np.flatnonzero(k == ko.max() + 1)[0]
    wa0, wa1 = rows[before, c["wa_norm"]], rows[after, c["wa_norm"]]
    assert abs(wa1 - wa0) <= 1e-3 * wa0, (wa0, wa1)
    # back in velocity control: the observer restarted and tracks the wind as at the start
    back = k > ko.max()
    assert np.isfinite(rows[back, c["d1_hat"]]).all()
    err0, amp0 = observer_error(sc, tmp_path, 20, 100)
    err1, amp1 = observer_error(sc, tmp_path, ko.max() + 20, sc.steps)
    assert err1 / amp1 < 0.5 and err0 / amp0 < 0.5, (err0, amp0, err1, amp1)
    # agent 1 (in-neighbours: the leader and agent 2) counted agent 2 missing meanwhile
    cols1, rows1 = read_csv(tmp_path / "agent1.csv")
    k1, miss1 = rows1[:, cols1.index("k")], rows1[:, cols1.index("n_missing")]
    assert (miss1[(k1 >= ko.min() + 5) & (k1 <= ko.max() - 5)] == 1).all()
    assert (miss1[k1 > ko.max() + 5] == 0).all()


def test_without_the_check_the_observer_takes_the_hover_for_wind(tmp_path):
    """Negative control of the test above: an agent that does not notice the mode change keeps
    commanding a vehicle that hovers, and its observer attributes the missing motion to a
    disturbance (d̂ winds up to the size of the command) and its learner trains on it."""
    sc, summaries, c, rows = _operator_takes_vehicle_3(tmp_path, "px4", detect=False)
    k = rows[:, c["k"]].astype(int)
    assert summaries[2].uncontrolled_ticks == 0
    window = (k >= 150) & (k < 300)
    assert np.isfinite(rows[window, c["d1_hat"]]).all()
    # in the loiter the vehicle does not move (the autopilot rejects the wind): the estimate
    # follows −(commanded speed) and the command grows with it; after the return it is still off
    err, _ = observer_error(sc, tmp_path, 150, 300)
    assert err > 3.0, err
    assert np.abs(rows[window, c["v"]]).max() > 3.0
    err_after, amp_after = observer_error(sc, tmp_path, 320, sc.steps)
    assert err_after / amp_after > 1.0, (err_after, amp_after)


class _RestartedVehicle:
    """A vehicle whose autopilot restarted (a SITL restarted by the launcher): its clock runs
    from 0 again, free and faster than the agent reads it (every read skips 15 ms), and no
    start barrier holds it at the swarm's start."""

    def __init__(self) -> None:
        self.t_ms = 1000  # the clock when the agent is back (before the start at 2 s)
        self.calls: list[str] = []

    def _sample(self):
        from swarm_ctl.link.common import VehicleSample

        return VehicleSample(self.t_ms, 0.0, 0.0, 0.0, 1.0, time.monotonic())

    def reconnect(self, timeout_s: float = 30.0):
        self.calls.append("reconnect")

    def request_streams(self, *args, **kw) -> None:
        self.calls.append("streams")

    def prepare(self, altitude_m: float, timeout_s: float = 60.0) -> None:
        self.calls.append("prepare")

    def next_sample(self, after_ms, timeout_s):
        self.t_ms += 15
        return self._sample()

    def latest_sample(self):
        return self._sample()

    def begin_velocity_control(self) -> None:
        self.calls.append("velocity control")


def test_an_agent_back_before_the_start_of_a_restarted_sitl_joins_past_the_start(tmp_path):
    """The SITL restarted mid-run (launch --restart-sitl) runs its clock from 0 without a start
    barrier: an agent set up again before the swarm's start waits for it and joins at the first
    sample past it (not only the start tick itself, which a free clock rarely hands it; CI of
    session 7: that agent ended "ready only at t = ...")."""
    sc = scenario(tmp_path, 1.0)
    vehicle = _RestartedVehicle()
    agent = Agent(sc, 1, vehicle, MemoryTransport(MemoryBus(), 1, [0]))
    s = recovery.recover(agent, vehicle._sample())
    start_ms = round(sc.swarm.start_s * 1000)
    assert start_ms <= s.time_boot_ms < start_ms + 15
    assert vehicle.calls == ["reconnect", "streams", "prepare", "velocity control"]
    # a first start in lock-step keeps its rule: the barrier's tick exactly, else a clear error
    vehicle.t_ms = 1000
    with pytest.raises(agent_mod.AgentError, match="ready only at t"):
        agent.wait_for_start()


class _LateOnce:
    """A transport whose state of tick ``tick`` reaches the neighbours ``late_s`` of wall time
    after it was published (a neighbour held up: starved of CPU, or its liveliness not yet
    known to be lost); everything else as ``inner``."""

    def __init__(self, inner, tick: int, late_s: float) -> None:
        self.inner, self.tick, self.late_s = inner, tick, late_s

    def publish(self, msg) -> None:
        if msg.tick != self.tick:
            self.inner.publish(msg)
            return
        threading.Timer(self.late_s, self.inner.publish, (msg,)).start()

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


def test_a_neighbour_late_within_the_neighbour_wait_costs_no_tick(tmp_path):
    """Lock-step: agent 1's state of one tick reaches agents 2 and 3 1.5 s late, within their
    2-s neighbour wait. They wait for it, and the SITL, which holds the clock, waits for them:
    no vehicle misses a tick and the run equals the reference simulation. (The SITL used to
    give up on a tick after 1 s while the agents wait up to 2 s for their neighbours: it
    integrated that tick with vehicles 2 and 3's previous commands, and a wait past two such
    budgets left a gap in an agent's own ticks, as in follower 6's log of the fault test on a
    loaded machine.)"""
    sc = scenario(tmp_path, 0.5)
    assert sc.swarm.neighbour_wait_s == 2.0  # premise: the default wait, longer than 1.5 s
    late = round(sc.swarm.start_s / sc.dt_s) + 20
    world = world_for(sc, tmp_path)
    assert world.core.cfg.lockstep_timeout_s > sc.swarm.neighbour_wait_s

    def wrap(i, tr):
        return _LateOnce(tr, late, 1.5) if i == 1 else tr

    summaries = fly(sc, tmp_path, world, wrap=wrap)
    assert world.core.counters["lockstep_timeouts"] == 0
    assert all(s.steps == sc.steps and s.missed_ticks == 0 for s in summaries.values())
    s3 = summaries[3]
    assert s3.missing_neighbour_ticks == 0 and s3.nbr_wait_p99_s > 0  # it waited, never missed
    got = merge(sc, tmp_path)
    ref = sim.simulate(sc, wire_float32=True)
    assert np.max(np.abs(got.pose - ref.pose)) <= 1e-6
