"""The [sitl] TOML schema, one-line errors, the CLI's overrides and exit status."""

from __future__ import annotations

import math
import tomllib

import pytest

from sitl_sim import cli
from sitl_sim.config import ConfigError, SitlConfig, config_from_dict, load_config

FULL = """
[scenario]            # other tables of a scenario file are ignored
name = "x"

[sitl]
schema_version = 1
count = 3
personality = "px4"
dt_s = 0.01
clock = "realtime"
speed_factor = 2.0
lockstep_timeout_s = 0.25
lockstep_drop_after = 0
wind_epoch = "boot"
tlog_timestamps = "sim"
signing_key = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f"
signing_allow_unsigned = ["RADIO_STATUS", "HEARTBEAT"]
max_ticks = 10
home = { lat_deg = 10.0, lon_deg = 20.0, alt_m = 5.0 }
limits = { max_speed_m_s = 3.0, velocity_lag_s = 0.1 }
wind = { kind = "turbulence", sigma = [0.5, 0.1], seed = 7 }

[sitl.ports]
host = "127.0.0.1"
api_local_base = 0
api_remote_base = 15540
gcs = false

[[sitl.vehicle]]
pose = [1.0, 2.0, 0.5]
personality = "ardupilot"
wind = { kind = "constant", mean = [0.5, 0.0] }

[[sitl.vehicle]]
pose = [3.0, 4.0, -0.5]
limits = { max_yaw_rate_rad_s = 1.0 }
api_remote_port = 16000
api_remote_host = "10.1.2.3"
"""


def test_full_schema(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(FULL)
    cfg = load_config(p)
    assert cfg.count == 3 and cfg.dt_s == 0.01 and cfg.clock == "realtime"
    assert cfg.signing_key == bytes(range(32)) and cfg.home_lat_deg == 10.0
    v0, v1, v2 = cfg.vehicles
    assert v0.personality == "ardupilot" and v1.personality == "px4"
    assert v0.wind.kind == "constant" and v0.wind.mean == (0.5, 0.0)
    assert v1.wind.kind == "turbulence" and v1.wind.seed == 7
    assert v1.limits.max_yaw_rate_rad_s == 1.0 and v1.limits.max_speed_m_s == 3.0
    assert v1.api_remote_port == 16000 and v2.pose == (10.0, 0.0, 0.0)
    # a vehicle's own remote host overrides the fleet's; the others keep the fleet's
    assert v1.api_remote(1, cfg) == ("10.1.2.3", 16000)
    assert v0.api_remote(0, cfg) == ("127.0.0.1", 15540) and v0.api_remote_host is None
    assert v2.api_remote(2, cfg) == ("127.0.0.1", 15542)
    assert not cfg.gcs_enabled and cfg.api_local_port_base == 0


def test_empty_document_gives_defaults():
    cfg = config_from_dict({})
    assert cfg == SitlConfig(start_unix_s=cfg.start_unix_s)
    assert cfg.count == 1 and math.isinf(cfg.vehicles[0].limits.max_speed_m_s)


@pytest.mark.parametrize(
    ("snippet", "message"),
    [
        ("[sitl]\nfoo = 1", "sitl.foo: unknown key"),
        (
            "[sitl]\nclock = 'fast'",
            "sitl.clock = 'fast': expected one of 'free', 'realtime', 'lockstep'",
        ),
        ("[sitl]\ndt_s = 0.0", "sitl.dt_s = 0.0: expected a number of seconds in 0.001 .. 1.0"),
        ("[sitl]\ncount = 0", "sitl.count = 0: expected an integer >= 1"),
        ("[sitl]\nschema_version = 2", "sitl.schema_version = 2: expected 1"),
        ("[sitl.ports]\ngcs_remote = 70000", "sitl.ports.gcs_remote = 70000"),
        # signing keys: the message never shows the value (it may be a real key)
        ("[sitl]\nsigning_key = 'zz'", "sitl.signing_key: not hex digits (value not shown)"),
        ("[sitl]\nsigning_key = '00'", "sitl.signing_key: 1 bytes (value not shown): expected 32"),
        ("[[sitl.vehicle]]\npersonality = 'inav'", "sitl.vehicle[0].personality = 'inav'"),
        ("[[sitl.vehicle]]\nwind = { kind = 'storm' }", "sitl.vehicle[0].wind.kind = 'storm'"),
        ("[[sitl.vehicle]]\nwind = { gusts = 1 }", "sitl.vehicle[0].wind.gusts: unknown key"),
        ("[[sitl.vehicle]]\npose = [1, 2]", "sitl.vehicle[0].pose = [1, 2]"),
        ("[sitl]\nlimits = { max_speed_m_s = -1.0 }", "sitl.vehicle[0].limits.max_speed_m_s"),
        ("[sitl]\nwind_epoch = 'now'", "sitl.wind_epoch = 'now'"),
        ("[sitl]\nsigning_allow_unsigned = ['NOPE']", "sitl.signing_allow_unsigned = 'NOPE'"),
        (
            "[[sitl.vehicle]]\napi_remote_host = 'agent-host'",
            "sitl.vehicle[0].api_remote_host = 'agent-host': expected an IPv4 address string",
        ),
        ("[[sitl.vehicle]]\napi_remote_host = 7", "sitl.vehicle[0].api_remote_host = 7"),
        ("[[sitl.vehicle]]\napi_remote_host = '10.0.0.256'", "vehicle[0].api_remote_host"),
        ("[sitl.ports]\napi_remote_host = '1.2.3'", "sitl.ports.api_remote_host = '1.2.3'"),
    ],
)
def test_errors_name_key_value_and_allowed(snippet, message):
    with pytest.raises(ConfigError) as exc:
        config_from_dict(tomllib.loads(snippet))
    text = str(exc.value)
    assert message in text and "\n" not in text


def test_cli_error_is_one_line_exit_2(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text("[sitl]\nclock = 'warp'\n")
    assert cli.main([str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "sitl.clock = 'warp'" in err
    assert cli.main([str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err


def test_cli_runs_with_overrides_and_prints_endpoints(tmp_path, capsys):
    p = tmp_path / "ok.toml"
    p.write_text(
        "[sitl.ports]\napi_local_base = 0\napi_remote_base = 9\ngcs_local = 0\ngcs_remote = 9\n"
    )
    assert (
        cli.main([str(p), "--count", "3", "--personality", "px4", "--lockstep", "--max-ticks", "5"])
        == 0
    )
    out = capsys.readouterr().out
    assert "3 vehicle(s), clock lockstep" in out and "sysid 3 px4" in out
    assert "udpin:127.0.0.1:11" in out and '"ticks": 5' in out


def test_with_overrides_and_fleet():
    cfg = SitlConfig.fleet(2, "px4").with_overrides(count=4, clock="realtime")
    assert cfg.count == 4 and cfg.vehicles[3].pose == (15.0, 0.0, 0.0)
    assert all(v.personality == "px4" for v in cfg.vehicles) and cfg.clock == "realtime"
    with pytest.raises(ConfigError):
        SitlConfig.fleet(2, poses=[(0.0, 0.0, 0.0)])
