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
        (lambda d: d["followers"][1].update(id=5), r"followers ids = \[1, 5, 3\]"),
        (  # a router deployment must not silently lose the mTLS it asked for
            lambda d: d.setdefault("swarm", {}).update(zenoh_config="r.json5", zenoh_tls=True),
            r"swarm\.zenoh_tls = true with swarm\.zenoh_config = 'r\.json5': not supported",
        ),
        (
            lambda d: d.setdefault("swarm", {}).update(zenoh_config="r.json5", zenoh_tls_dir="p"),
            r"swarm\.zenoh_tls_dir with swarm\.zenoh_config = 'r\.json5': not supported",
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
