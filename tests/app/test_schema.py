"""The one table-validation helper (swarm_common.schema): typed fields, defaults, ranges,
choices, lists and unknown keys, in the scenario's phrasing and the SITL's."""

from __future__ import annotations

import pytest

from swarm_common.schema import (
    REQUIRED,
    ConfigError,
    Field,
    Table,
    check_choice,
    check_endpoint,
    reject_unknown,
)

FIELDS = [
    Field("dt_s", float, REQUIRED, lo=0.0, lo_open=True, hi=1.0),
    Field("kind", str, "a", choices=("a", "b")),
    Field("gain", float, (1.0, 2.0), length=2, lo=0.0),
    Field("lambda", float, 0.5, attr="lam"),
    Field("n", int, 3, lo=1),
]


def test_read_fills_defaults_and_attr_names():
    t = Table("f.toml", "obs", {"dt_s": 1, "gain": [3, 4]})
    assert t.read(FIELDS) == {"dt_s": 1.0, "kind": "a", "gain": (3.0, 4.0), "lam": 0.5, "n": 3}
    t.done()  # every key was read


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({}, "f.toml: obs.dt_s is missing (required)"),
        ({"dt_s": 0.0}, "f.toml: obs.dt_s = 0.0: must be > 0.0"),
        ({"dt_s": 2}, "f.toml: obs.dt_s = 2.0: must be <= 1.0"),
        ({"dt_s": "x"}, "f.toml: obs.dt_s = 'x': must be of type float"),
        ({"dt_s": float("nan")}, "f.toml: obs.dt_s = nan: must be a number"),
        ({"dt_s": 0.1, "kind": "c"}, "f.toml: obs.kind = 'c': must be one of a, b"),
        ({"dt_s": 0.1, "gain": [1.0]}, "f.toml: obs.gain = [1.0]: must be a list of 2 numbers"),
        ({"dt_s": 0.1, "gain": [1.0, -1.0]}, "f.toml: obs.gain = -1.0: must be >= 0.0"),
        ({"dt_s": 0.1, "n": True}, "f.toml: obs.n = True: must be of type int"),
    ],
)
def test_each_mistake_is_one_line_naming_the_key(data, message):
    with pytest.raises(ConfigError) as exc:
        Table("f.toml", "obs", data).read(FIELDS)
    assert str(exc.value) == message


def test_a_key_never_read_is_unknown():
    t = Table("f.toml", "obs", {"dt_s": 0.1, "colour": "red"})
    t.read(FIELDS)
    with pytest.raises(ConfigError) as exc:
        t.done()
    assert str(exc.value) == (
        "f.toml: obs.colour: unknown key (allowed here: dt_s, gain, kind, lambda, n)"
    )


def test_the_sitl_phrasing():
    with pytest.raises(ConfigError) as exc:
        reject_unknown({"pose": 1, "zz": 2}, ["lockstep", "pose"], "sitl.vehicle[0]")
    assert str(exc.value) == "sitl.vehicle[0].zz: unknown key (allowed: lockstep, pose)"
    with pytest.raises(ConfigError) as exc:
        check_choice("sitl.clock", "fast", ("free", "lockstep"))
    assert str(exc.value) == "sitl.clock = 'fast': expected one of 'free', 'lockstep'"


def test_endpoints_are_checked_as_strings():
    assert check_endpoint("tls/10.0.0.1:7447") == "tls/10.0.0.1:7447"
    with pytest.raises(ValueError, match=r"r = 'udp/h:1': must be tcp/HOST:PORT or tls/"):
        check_endpoint("udp/h:1", "r")
