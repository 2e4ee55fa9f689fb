"""The scenario's autopilot boot parameters ([vehicle.params], e.g. a geofence) and the
geofence line of a launch's summary: bad input is one line naming the key."""

from __future__ import annotations

import pytest

from swarm_ctl import config, report
from swarm_ctl.config import ConfigError
from swarm_ctl.launch.sitl_setup import sitl_config, write_sitl_toml


def test_vehicle_params_reach_every_vehicle_of_the_sitl(tmp_path):
    sc = config.load("paper", overrides={"vehicle": {"params": {"FENCE_ENABLE": 1}}})
    assert sc.vehicle.params == (("FENCE_ENABLE", 1.0),)
    vehicles = sitl_config(sc, tmp_path, realtime=False)["sitl"]["vehicle"]
    assert [v["params"] for v in vehicles] == [{"FENCE_ENABLE": 1.0}] * (sc.n + 1)
    write_sitl_toml(sc, tmp_path, realtime=False, runs_sitl=True)
    assert "FENCE_ENABLE = 1.0" in (tmp_path / "sitl.toml").read_text()
    plain = config.load("paper")  # the paper's scenario: no params, the SITL table unchanged
    assert plain.vehicle.params == () and "params" not in sitl_config(plain, tmp_path, False)[
        "sitl"]["vehicle"][0]  # fmt: skip


def test_bad_vehicle_params_are_one_line_naming_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"vehicle\.params\.FENCE_RADIUS = 'far': expected a "
                       "finite number"):  # fmt: skip
        config.load("paper", overrides={"vehicle": {"params": {"FENCE_RADIUS": "far"}}})
    sc = config.load("paper", overrides={"vehicle": {"params": {"GF_ACTION": 1}}})  # PX4's
    with pytest.raises(ConfigError) as exc:
        write_sitl_toml(sc, tmp_path, realtime=False, runs_sitl=True)
    msg = str(exc.value)
    assert "\n" not in msg and "GF_ACTION" in msg and "not a ardupilot autopilot parameter" in msg
    assert not (tmp_path / "sitl.toml").exists()  # nothing written, nothing started


def test_geofence_line_names_the_vehicle_where_and_when():
    agents = {"2": {"geofence_breaches": [{"t_s": 3.5, "x_m": 1.0, "y_m": -2.25,
                                           "text": "Circle fence breached", "mode": "RTL"}]},
              "1": {"geofence_breaches": []}}  # fmt: skip
    m = {"geofence_breaches": report.geofence_breaches(agents)}
    assert m["geofence_breaches"][0]["agent"] == 2
    assert report.geofence_line(m) == ("WARNING: geofence breached: UAV2 at (1.00, -2.25) m, "
                                       "t = 3.50 s (Circle fence breached, now RTL)")  # fmt: skip
    assert report.geofence_line({"geofence_breaches": []}) == ""
