"""The separation layer in the reference simulation: off by default for the paper (its results
unchanged), on for ``--count`` swarms, a bad ``[safety]`` key named in one line, and runs
where it holds r with the negative control (the same run with the layer off goes below r)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_ctl import config, fleet, metrics, report, sim
from swarm_ctl.config import ConfigError
from swarm_ctl.launch import scenario_data


def _min_sep(res) -> float:
    sc = res.scenario
    alt = np.broadcast_to(sc.altitudes(), (*res.pose.shape[:1], sc.n + 1))
    pos = np.concatenate([res.pose[:, 0, :, :2], alt[..., None]], axis=-1)
    return metrics.min_separation(pos)[0]


def test_off_for_the_paper_and_every_shipped_config_on_for_count_swarms():
    for path in sorted(config.CONFIG_DIR.glob("*.toml")):
        assert not config.load(path).safety.enabled, path.name
    _, data = scenario_data(None, count=4, topology="ring")
    sc = config.parse(data)
    assert sc.safety.enabled and sc.safety.min_separation_m == fleet.SAFETY_RADIUS_M
    _, data = scenario_data(None, count=4, overrides={"safety": {"min_separation_m": 0.0}})
    assert not config.parse(data).safety.enabled  # an explicit 0 turns it off


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("min_separation_m", -1.0, "safety.min_separation_m = -1.0: must be >= 0"),
        ("horizon_s", 0.0, "safety.horizon_s = 0.0: must be > 0"),
        ("radius", 1.0, "radius"),
    ],
)
def test_a_bad_safety_key_is_one_line_naming_it(key, value, says):
    with pytest.raises(ConfigError) as exc:
        config.load(None, {"safety": {key: value}})
    msg = str(exc.value)
    assert says in msg and "\n" not in msg


def _paper(r: float, duration_s: float = 8.0):
    sc = config.load(
        None, {"safety": {"min_separation_m": r}, "timing": {"duration_s": duration_s}}
    )
    return sim.simulate(sc)


def test_paper_scenario_held_apart_and_the_verdict_says_so_and_why_no_consensus():
    res = _paper(1.0)
    assert _min_sep(res) >= 1.0
    m = report.run_metrics(res)
    sf = m["safety"]
    assert sf["held"] and sf["active_ticks"] > 0 and 0 < sf["active_pct"] <= 100
    assert sf["du_max"] > 0 and sf["us_per_tick"] > 0
    line = report.verdict_line(m)
    assert "held apart (min" in line and "NOT held" not in line
    assert "exact consensus and the separation conflict" in line  # δ = 0: every slot the same
    assert any("safety: r = 1 m, changed" in s for s in report.summary_lines(m))


def test_paper_scenario_without_the_layer_goes_below_r():  # the negative control
    res = _paper(0.0)
    assert _min_sep(res) < 1.0
    m = report.run_metrics(res)
    assert "held apart" not in report.verdict_line(m)


def _everyone_onto_the_leader(r: float):
    over = {"safety": {"min_separation_m": r}, "timing": {"duration_s": 6.0}}
    _, data = scenario_data(None, count=8, topology="random", formation="none", overrides=over)
    return sim.simulate(config.parse(data))


def test_count_swarm_on_a_collision_course_is_held_apart_and_collides_without():
    on = _everyone_onto_the_leader(1.0)
    assert _min_sep(on) >= 1.0
    assert report.run_metrics(on)["safety"]["held"]
    off = _everyone_onto_the_leader(0.0)
    assert _min_sep(off) < 1.0


def test_multicopter_frame_is_held_apart_and_collides_without():
    def run(r: float):
        over = {"safety": {"min_separation_m": r}, "timing": {"duration_s": 6.0}}
        return sim.simulate(config.load("paper-multicopter", over))

    assert _min_sep(run(1.0)) >= 1.0
    assert _min_sep(run(0.0)) < 1.0


def test_a_run_without_a_record_of_the_layer_does_not_claim_the_layer_held_it():
    # a launched swarm whose agents' logs carry no record of the layer (agents of an older
    # version, merged from several hosts)
    m = {
        "consensus": {"reached": True, "at_s": 20.0, "band_pct": 5.0, "worst_pos_m": 0.01},
        "separation": {"min_m": 3.8},
        "safety": {"enabled": True, "radius_m": 1.0, "held": True, "applied": False},
    }
    line = report.verdict_line(m)
    assert "held apart" not in line and "no record of the separation layer" in line
