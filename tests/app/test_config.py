"""Scenario loading: every mistake is one line naming the key, the value and what is allowed."""

import tomllib

import pytest

from swarm_ctl import cli, config
from swarm_ctl.config import ConfigError


def raw(name="paper"):
    with open(config.resolve(name), "rb") as fh:
        return tomllib.load(fh)


def test_shipped_configs_load():
    for name in ("paper", "paper_literal", "paper_literal_init", "six_followers"):
        sc = config.load(name)
        assert sc.n >= 3
    assert config.load("paper_literal").observer.scheme == "explicit"
    lit = config.load("paper_literal").learning
    assert (lit.normalized_gradient, lit.feedforward, lit.features, lit.init) == (
        False, "off", "global", "zero")  # fmt: skip
    assert config.load("six_followers").graph.unreachable(removed=[1]) == []


def test_preset_supplies_defaults_and_explicit_keys_win():
    d = raw()
    d["controller"]["preset"] = "literal"
    del d["observer"]["scheme"]
    d["learning"]["features"] = "body"
    sc = config.parse(d)
    assert sc.observer.scheme == "explicit"  # from the preset
    assert sc.learning.features == "body"  # written explicitly
    assert sc.learning.feedforward == "off"


@pytest.mark.parametrize(
    ("vehicle", "observer", "assumed"),
    [
        ({}, {}, 0.0),  # the paper's unicycle: the paper's observer
        ({"velocity_lag_s": 0.1}, {}, 0.1),  # a lagged unicycle: its lag
        ({"frame": "multicopter"}, {}, 0.15),  # ArduCopter's ATC_INPUT_TC
        ({"frame": "multicopter", "personality": "px4"}, {}, (1 + 0.2) / 1.8),  # MPC_XY_VEL_*_ACC
        ({"frame": "multicopter", "velocity_lag_s": 0.6}, {}, 0.6),
        ({"frame": "multicopter"}, {"model_lag_s": 0}, 0.0),  # the paper's model, asked for
        ({"frame": "multicopter"}, {"model_lag_s": 0.3}, 0.3),
    ],
)
def test_the_observer_assumes_the_vehicles_lag_unless_told(vehicle, observer, assumed):
    d = raw()
    d["vehicle"].update(vehicle)
    d["observer"].update(observer)
    assert config.parse(d).observer.model_lag_s == pytest.approx(assumed)


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (lambda d: d["observer"].update(alpah=1.0), r"observer\.alpah: unknown key"),
        (lambda d: d.update(colour="red"), r"colour: unknown key"),
        (lambda d: d["timing"].pop("dt_s"), r"timing\.dt_s is missing"),
        (lambda d: d["timing"].update(dt_s=-0.005), r"timing\.dt_s = -0\.005: must be > 0"),
        (
            lambda d: d["timing"].update(dt_s="fast"),
            r"timing\.dt_s = 'fast': must be of type float",
        ),
        (
            lambda d: d["observer"].update(scheme="implicit"),
            r"observer\.scheme = 'implicit': must be one of explicit, semi_implicit",
        ),
        (
            lambda d: d["learning"].update(optimizer="adam"),
            r"learning\.optimizer = 'adam': must be one of sgd, paper_momentum, heavy_ball",
        ),
        (
            lambda d: d["vehicle"].update(personality="inav"),
            r"vehicle\.personality = 'inav': must be one of ardupilot, px4",
        ),
        (
            lambda d: d["leader"].update(initial=[1.0, 2.0]),
            r"leader\.initial = \[1\.0, 2\.0\]: must be a list of 3",
        ),
        (lambda d: d["graph"].update(pins=[]), r"graph: no spanning tree .* followers \[1, 2, 3\]"),
        (lambda d: d["graph"].update(edges=[[1, 1, 1.0]]), r"graph: edge \(1, 1\): self loop"),
        (
            lambda d: d["learning"].update(state_weight=[[1, 2], [3, 4]]),
            r"learning\.state_weight = .*: must be a 3x3 matrix",
        ),
        (lambda d: d.update(schema_version=9), r"schema_version = 9: must be 1"),
        (
            lambda d: d["learning"].update(init="optimal"),
            r"learning\.init = 'optimal': must be one of riccati, zero, own_value",
        ),
        (
            lambda d: d["learning"].update(feedforward=True),
            r"learning\.feedforward = True: must be of type str",
        ),
        (
            lambda d: d["learning"].update(feedforward="mean"),
            r"learning\.feedforward = 'mean': must be one of neighbours, leader, off",
        ),
        (
            lambda d: d["learning"].update(actor_gain_scale=-1.0),
            r"learning\.actor_gain_scale = -1\.0: must be >= 0",
        ),
        (
            lambda d: d["learning"].update(init="zero", critic_scale=0.5),
            r"learning\.critic_scale = 0\.5: has no effect with init = \"zero\"",
        ),
        (
            lambda d: d["learning"].update(actor_gain_scale=900.0),
            r"learning\.actor_gain_scale = 900\.0: this actor has no finite value",
        ),
        (
            lambda d: d["learning"].update(actor="greedy", features="global"),
            r"learning\.actor = \"greedy\": needs features = \"body\"",
        ),
        (
            lambda d: d["learning"].update(actor="hewer"),
            r"learning\.actor = \"hewer\": needs critic = \"lstd\"",
        ),
        (
            lambda d: d["learning"].update(critic="lstd", lstd_offpolicy="yes"),
            r"learning\.lstd_offpolicy = 'yes': must be of type bool",
        ),
        (
            lambda d: d["learning"].update(critic="lstd", lstd_min_excitation=2.0),
            r"learning\.lstd_min_excitation = 2\.0: must be <= 1",
        ),
        (
            lambda d: d["learning"].update(neighbour_cost="off"),
            r"learning\.neighbour_cost = 'off': must be of type bool",
        ),
        (
            lambda d: d["learning"].update(enabled="no"),
            r"learning\.enabled = 'no': must be of type bool",
        ),
        (
            lambda d: d["observer"].update(model_lag_s="fast"),
            r"observer\.model_lag_s = 'fast': must be \"auto\" \(the vehicle's lag\) or seconds",
        ),
        (lambda d: d["observer"].update(model_lag_s=-0.1), r"observer\.model_lag_s = -0\.1: must"),
        (lambda d: d["observer"].update(model_lag_s=True), r"observer\.model_lag_s = True: must"),
        (lambda d: d["followers"][1].update(id=5), r"followers ids = \[1, 5, 3\]"),
        (  # certificates that would not be used are an error, never silently dropped
            lambda d: d.setdefault("swarm", {}).update(zenoh_tls_dir="p"),
            r"swarm\.zenoh_tls_dir = 'p' with swarm\.zenoh_tls = false",
        ),
        (
            lambda d: d.setdefault("swarm", {}).update(zenoh_fabric="star"),
            r"swarm\.zenoh_fabric = 'star': must be one of mesh, router",
        ),
        (
            lambda d: d.setdefault("swarm", {}).update(observer_command="flown"),
            r"swarm\.observer_command = 'flown': must be one of auto, sent, reported",
        ),
        (
            lambda d: d.setdefault("swarm", {}).update(
                zenoh_fabric="router", zenoh_router="udp/1.2.3.4:7447"
            ),
            r"swarm\.zenoh_router = 'udp/1\.2\.3\.4:7447': must be tcp/HOST:PORT or tls/",
        ),
        (
            lambda d: d.setdefault("swarm", {}).update(
                zenoh_fabric="mesh", zenoh_router="tcp/1.2.3.4:7447"
            ),
            r"swarm\.zenoh_router = .* with swarm\.zenoh_fabric = 'mesh'",
        ),
        (  # a router deployment must not silently lose the mTLS it asked for
            lambda d: d.setdefault("swarm", {}).update(
                zenoh_fabric="router", zenoh_tls=True, zenoh_router="tcp/1.2.3.4:7447"
            ),
            r"swarm\.zenoh_router = 'tcp/1\.2\.3\.4:7447': must be tls/HOST:PORT with swarm",
        ),
        (
            lambda d: d.setdefault("swarm", {}).update(
                zenoh_fabric="router", zenoh_config="r.json5"
            ),
            r"swarm\.zenoh_fabric = 'router' with swarm\.zenoh_config = 'r\.json5'",
        ),
    ],
)
def test_bad_configs_name_key_value_and_allowed(mutate, pattern):
    d = raw()
    mutate(d)
    with pytest.raises(ConfigError, match=pattern):
        config.parse(d, "paper.toml")


def test_cli_prints_one_line_and_exits_2_for_user_mistakes(tmp_path, capsys):
    assert cli.main(["simulate", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such config file" in err[0] and "Traceback" not in err[0]
    bad = tmp_path / "bad.toml"
    bad.write_text("schema_version = 1\nname = [\n")
    assert cli.main(["simulate", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert cli.main(["reproduce", "--trials", "0"]) == 2
    assert "--trials = 0" in capsys.readouterr().err


def test_initial_policies_and_switches_reach_the_controller():
    """init / scales / enabled / feedforward from the TOML reach the weights and the params."""
    import numpy as np

    from swarm_ctl import sim
    from swarm_ctl.core import learning

    ids = np.array([1, 2, 3])
    sc = config.load("paper", {"learning": {"init": "riccati", "actor_gain_scale": 0.0,
                                            "critic_scale": 2.0, "feedforward": "leader",
                                            "enabled": False}})  # fmt: skip
    wc, wa = config.initial_weights(sc, ids, np.zeros(3))
    ws, _ = learning.riccati_init(sc.graph.gain, 0.5, 0.05, np.zeros(3), sc.learner_params(),
                                  sc.dt_s)  # fmt: skip
    np.testing.assert_allclose(wc, 2.0 * ws)
    assert not wa.any()
    p = sim.controller_params(sc)
    assert (p.learn, p.feedforward, p.leader_command) == (False, "leader", (0.5, 0.05))
    d = config.load("paper")  # the default does not start at the optimum it learns
    assert (d.preset, d.learning.init, d.learning.actor_gain_scale) == (
        "policy_iteration", "own_value", 0.3)  # fmt: skip
    assert config.load("paper", {"controller": {"preset": "corrected"}}).learning.init == "riccati"
