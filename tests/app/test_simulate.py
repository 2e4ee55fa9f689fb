"""`swarm-ctl simulate` outputs and the float32 wire model; `reproduce` end to end (short)."""

import json
import math

import numpy as np

from swarm_common.frames import ned_to_paper, paper_to_ned, wire_pose
from swarm_ctl import cli, config, report, sim


def test_simulate_writes_exact_trajectory_metrics_and_figures(tmp_path):
    m = cli.simulate_main("paper", tmp_path, duration_s=2.0, progress=False)
    assert m["steps"] == 400
    rows = report.read_trajectory_csv(tmp_path / "trajectory.csv")
    assert rows.shape == (400 * 4, len(report.TRAJECTORY_COLUMNS))
    # full round-trip precision: re-running gives bit-identical numbers
    res = sim.simulate(config.load("paper", {"timing": {"duration_s": 2.0}}))
    table = report.trajectory_table(res)
    np.testing.assert_array_equal(np.isnan(rows), np.isnan(table))
    ok = ~np.isnan(table)
    np.testing.assert_array_equal(rows[ok], table[ok])
    meta = json.loads((tmp_path / "metrics.json").read_text())
    assert meta["scenario"] == "paper" and meta["steps"] == 400
    for png in ("disturbance", "weights", "cost", "state_errors", "trajectory"):
        assert (tmp_path / f"{png}.png").stat().st_size > 10_000


def test_wire_pose_matches_the_scalar_frame_conversions_bit_for_bit():
    rng = np.random.default_rng(5)
    pose = rng.normal(scale=50, size=(200, 3))
    pose[:, 2] = rng.uniform(-20, 20, size=200)
    w = wire_pose(pose)
    for p, q in zip(pose, w, strict=True):
        n, e, yaw = paper_to_ned(*p)
        back = ned_to_paper(float(np.float32(n)), float(np.float32(e)), float(np.float32(yaw)))
        assert back == tuple(q)
    assert np.max(np.abs(w[:, :2] - pose[:, :2])) < 1e-5


def test_float32_wire_changes_little_and_plain_run_is_deterministic():
    sc = config.load("paper", {"timing": {"duration_s": 5.0}})
    a = sim.simulate(sc)
    b = sim.simulate(sc)
    np.testing.assert_array_equal(a.pose, b.pose)
    c = sim.simulate(sc, wire_float32=True)
    diff = np.abs(c.pose - a.pose).max()
    assert 0 < diff < 1e-3


def test_trials_are_seeded_and_spread_around_the_paper():
    sc = config.load("paper")
    p = sim.initial_poses(sc, 5, randomise=True)
    np.testing.assert_array_equal(p[0], sim.initial_poses(sc)[0])
    np.testing.assert_array_equal(p, sim.initial_poses(sc, 5, randomise=True))
    dev = np.abs(p[1:, 1:] - p[0, 1:])
    assert dev[..., :2].max() <= 0.2 and dev[..., 2].max() <= 0.1 and dev.max() > 0
    np.testing.assert_array_equal(p[:, 0], np.repeat(p[:1, 0], 5, axis=0))  # leader fixed


def test_batched_trials_equal_separate_runs():
    sc = config.load("paper", {"timing": {"duration_s": 1.0}})
    p = sim.initial_poses(sc, 3, randomise=True)
    both = sim.simulate(sc, p)
    for m in range(3):
        one = sim.simulate(sc, p[m : m + 1])
        np.testing.assert_allclose(both.pose[:, m], one.pose[:, 0], rtol=0, atol=1e-12)


def test_reproduce_short_run_writes_both_tables_and_figures(tmp_path, capsys):
    from swarm_ctl.reproduce import reproduce

    summary = reproduce("paper", tmp_path, trials=2, progress=False, duration_s=12.0,
                        scheduler="serial", learning=False)  # fmt: skip
    out = capsys.readouterr().out
    assert "Table 1" in out and "Table 2" in out and "heavy-ball" in out and "SG 2ρ" in out
    for f in ("table1.csv", "table2.csv", "tables.txt", "reproduce.json"):
        assert (tmp_path / f).exists()
    for k in range(3, 9):
        assert len(list(tmp_path.glob(f"fig{k}_*.png"))) == 1
    rows = (tmp_path / "table1.csv").read_text().splitlines()
    assert rows[0].startswith("observer,metric,variant")
    assert len(rows) == 1 + 2 * 4 * 2
    assert summary["trials"] == 2
    # the printed explicit INESO is visibly worse than the semi-implicit one
    t1 = {(r[0], r[1], r[2]): float(r[3]) for r in (x.split(",") for x in rows[1:])}
    assert t1[("ineso", "steady", "literal")] > 10 * t1[("ineso", "steady", "corrected")]
    assert math.isfinite(t1[("leso", "mse", "corrected")])


def test_reproduce_learning_table_lists_every_start_mode_and_feedforward(tmp_path, capsys):
    """The learning table, its CSV and the weight-distance figure (1 trial, 1 s: the shape of
    the output; the figures themselves are measured in docs/learning.md)."""
    from swarm_ctl.reproduce import STARTS, reproduce

    reproduce("paper", tmp_path, trials=1, progress=False, duration_s=0.5, scheduler="serial",
              paper=False)  # fmt: skip
    out = capsys.readouterr().out
    assert "Learning" in out and "Kanayama" in out and "Optimiser ablation" in out
    assert "Policy iteration with LSTD evaluation" in out
    assert (tmp_path / "fig_weight_distance.png").exists()
    assert not (tmp_path / "table1.csv").exists()  # paper=False: the learning part only
    rows = [r.split(",") for r in (tmp_path / "learning.csv").read_text().splitlines()[1:]]
    starts = {(r[0], r[1], r[2]) for r in rows if r[0] in ("neighbours", "leader")}
    assert len(starts) == 2 * (2 * len(STARTS) + 1)
    # frozen starts keep their initial distance: the optimum 0, actor x0.3 exactly 0.7
    got = {(r[0], r[1], r[2], r[3]): float(r[4]) for r in rows}
    assert got[("neighbours", "riccati", "frozen", "actor_dist_mean")] == 0.0
    assert abs(got[("leader", "own_x0.3", "frozen", "actor_dist_mean")] - 0.7) < 1e-9
    trials = (tmp_path / "trials.csv").read_text().splitlines()
    assert trials[0].startswith("config,overrides,trial,conv_s")
    from swarm_ctl.reproduce import HEWER_STARTS

    hewer = {(r[1], r[2]) for r in rows if r[0] == "hewer"}
    assert hewer == {(s, lr) for s in HEWER_STARTS for lr in ("LSTD + Hewer",
                                                              "default (TD + greedy)")}  # fmt: skip


def test_hewer_policy_iteration_steps_the_actor_when_an_evaluation_window_closes():
    """In the closed loop (controller.step passes the flown input for the off-policy
    correction): the actor is held for the first 2-s window, then it is exactly the greedy
    policy of the critic that window evaluated."""
    from swarm_ctl.core import learning

    over = {"timing": {"duration_s": 2.5},
            "learning": {"critic": "lstd", "actor": "hewer", "lstd_offpolicy": True,
                         "lstd_window_s": 2.0, "lstd_eps": 1e-2, "lstd_reg": 1e-4}}  # fmt: skip
    sc = config.load("paper", over)
    ids = np.arange(1, sc.n + 1)
    w_c0, w_a0 = config.initial_weights(sc, ids, sim.initial_poses(sc)[0, 1:, 2])
    held = sim.simulate(sc, steps=399)  # the first window is still open
    np.testing.assert_array_equal(held.final_w_a[0], w_a0)
    res = sim.simulate(sc)
    assert not np.allclose(res.final_w_c[0], w_c0)  # the window's evaluation moved the critic
    lp = sc.learner_params()
    greedy = learning.greedy_actor(res.final_w_c[0], sc.graph.gain, lp, sc.dt_s)
    np.testing.assert_allclose(res.final_w_a[0], greedy, rtol=1e-12)
