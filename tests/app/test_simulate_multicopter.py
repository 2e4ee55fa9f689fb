"""``swarm-ctl simulate`` in the multicopter frame (swarm_common.multicopter): the paper's
controller flies away there, and the run says so with the diverged exit status."""

from __future__ import annotations

from swarm_ctl import cli
from swarm_ctl.config import DEFAULT_CONFIG


def test_a_swarm_that_flies_away_exits_diverged_and_says_so(tmp_path, capsys):
    """The paper's controller on a lagged multicopter (0.3 s, paper wind as air velocity):
    kilometres of error with every step finite, exit status 3, and the verdict says why.
    (ArduCopter's acceleration and jerk limits, WPNAV_ACCEL and PSC_JERK_XY, lifted: with
    them the same swarm is slower to leave, tens of metres in 12 s.)"""
    cfg = tmp_path / "mc.toml"
    text = DEFAULT_CONFIG.read_text().replace(
        'personality = "ardupilot"',
        'personality = "ardupilot"\nframe = "multicopter"\nvelocity_lag_s = 0.3\n'
        "max_accel_m_s2 = 1e4\nmax_jerk_m_s3 = 1e6",
    )
    cfg.write_text(text)
    code = cli.main(["simulate", str(cfg), "--no-figures", "--duration", "12",
                     "--out", str(tmp_path / "out")])  # fmt: skip
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 3, out[-1]
    assert out[-1].startswith("consensus: NOT reached (diverged: flew away"), out[-1]
    assert "guard resets" in out[-1]


def test_multicopter_only_keys_are_refused_in_the_unicycle_frame(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace(
        'personality = "ardupilot"', 'personality = "ardupilot"\n'
        "max_accel_m_s2 = 2.0"))  # fmt: skip
    assert cli.main(["simulate", str(cfg), "--no-figures", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "vehicle.max_accel_m_s2" in err[0] and "multicopter" in err[0]
