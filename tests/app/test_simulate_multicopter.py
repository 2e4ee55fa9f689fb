"""``swarm-ctl simulate`` in the multicopter frame (swarm_common.multicopter): the paper's
controller flies away there, and the run says so with the diverged exit status."""

from __future__ import annotations

import pytest

from swarm_ctl import cli
from swarm_ctl.config import DEFAULT_CONFIG


def test_a_swarm_that_flies_away_exits_diverged_and_says_so(tmp_path, capsys):
    """The paper's observer as printed (``model_lag_s = 0``: no velocity-loop model) on a
    lagged multicopter (0.3 s, paper wind as air velocity): kilometres of error with every
    step finite, exit status 3, and the verdict says why. (ArduCopter's acceleration and jerk
    limits, WPNAV_ACCEL and PSC_JERK_XY, lifted: with them the same swarm is slower to leave,
    tens of metres in 12 s.)"""
    cfg = tmp_path / "mc.toml"
    text = (
        DEFAULT_CONFIG.read_text()
        .replace(
            'personality = "ardupilot"',
            'personality = "ardupilot"\nframe = "multicopter"\nvelocity_lag_s = 0.3\n'
            "max_accel_m_s2 = 1e4\nmax_jerk_m_s3 = 1e6",
        )
        .replace("[observer]\n", "[observer]\nmodel_lag_s = 0\n")
    )
    cfg.write_text(text)
    code = cli.main(["simulate", str(cfg), "--no-figures", "--duration", "12",
                     "--out", str(tmp_path / "out")])  # fmt: skip
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 3, out[-1]
    assert out[-1].startswith("consensus: NOT reached (diverged: flew away"), out[-1]
    assert "guard resets" in out[-1]


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_the_paper_config_in_the_multicopter_frame_flies_on_the_defaults(personality):
    """configs/paper.toml with only the frame changed, as a new user tries it: the observer's
    ``model_lag_s = "auto"`` takes the autopilot's own velocity-loop lag (ArduCopter's
    ATC_INPUT_TC 0.15 s, PX4's MPC_XY_VEL_*_ACC 0.667 s) and the paper's gains fly the swarm
    into the band with no guard reset; the paper's observer (``model_lag_s = 0``) does not."""
    over = {"vehicle": {"frame": "multicopter", "personality": personality},
            "timing": {"duration_s": 30.0}}  # fmt: skip
    m, line = _verdict("paper", over)
    assert m["consensus"]["reached"] and sum(m["guard_resets"]) == 0, line
    off, line = _verdict("paper", {**over, "observer": {"model_lag_s": 0.0}})
    assert not off["consensus"]["reached"], line


def test_multicopter_only_keys_are_refused_in_the_unicycle_frame(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace(
        'personality = "ardupilot"', 'personality = "ardupilot"\n'
        "max_accel_m_s2 = 2.0"))  # fmt: skip
    assert cli.main(["simulate", str(cfg), "--no-figures", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "vehicle.max_accel_m_s2" in err[0] and "multicopter" in err[0]


def _verdict(cfg: str, over: dict) -> tuple[dict, str]:
    from swarm_ctl import config, report, sim

    res = sim.simulate(config.load(cfg, over))
    m = report.run_metrics(res)
    return m, report.verdict_line(m)


def test_the_lag_aware_controller_flies_the_lagged_multicopter_and_its_control_does_not():
    """configs/paper-multicopter.toml (τ = τ_m = 0.6 s, paper wind as air velocity), 40 s: consensus inside the 5 % band with a steady error below
    0.1 m and no guard reset; the observer tracks the wind's effect (its estimate against
    swarm_common.multicopter.wind_effect); with compensate = false it is not reached."""
    lag = {"vehicle": {"velocity_lag_s": 0.6}, "observer": {"model_lag_s": 0.6},
           "timing": {"duration_s": 40.0}}  # fmt: skip
    m, line = _verdict("paper-multicopter", lag)
    assert m["consensus"]["reached"], line
    assert m["consensus_metrics"]["ss_pos_m"] < 0.1 and sum(m["guard_resets"]) == 0
    assert m["observer_metrics"]["1"]["steady"] < 0.05
    off, line = _verdict("paper-multicopter", {**lag, "controller": {"compensate": False}})
    assert not off["consensus"]["reached"], line
    assert off["consensus_metrics"]["ss_pos_m"] > 3 * m["consensus_metrics"]["ss_pos_m"]


def test_the_unicycle_with_a_lag_and_a_model_twice_too_slow_reaches_consensus():
    """The unicycle frame, velocity_lag_s 0.3 s, the controller assuming 0.6 s (a separate
    key), the paper's wind, 40 s: reached, no guard reset."""
    over = {"vehicle": {"velocity_lag_s": 0.3}, "timing": {"duration_s": 40.0},
            "observer": {"model_lag_s": 0.6, "alpha": 10.172598565961326,
                         "zeta": 10.12927773359105}}  # fmt: skip
    m, line = _verdict("paper", over)
    assert m["consensus"]["reached"] and sum(m["guard_resets"]) == 0, line


def test_the_learner_skips_what_the_autopilots_limits_shaped():
    """configs/paper-multicopter.toml at a 0.1 s lag under ArduCopter's jerk limit (PSC_JERK_XY
    5 m/s³), the seeded trial that used to fly away (1.9 km, 71 guard resets: the actor charged
    the limiter's shaping to its own weights): with the transitions the limits shaped left out
    of learning it reaches consensus with no guard reset."""
    from swarm_ctl import config, report, sim

    sc = config.load("paper-multicopter", {"vehicle": {"velocity_lag_s": 0.1},
                                           "observer": {"model_lag_s": 0.1},
                                           "timing": {"duration_s": 40.0}})  # fmt: skip
    res = sim.simulate(sc, sim.initial_poses(sc, 20, randomise=True)[16:17])
    m = report.run_metrics(res, 0)
    assert m["consensus"]["reached"] and sum(m["guard_resets"]) == 0, report.verdict_line(m)
