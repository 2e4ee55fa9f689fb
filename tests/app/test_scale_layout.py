"""Swarms up to MAVLink's 255 system ids: the port layouts, instances, the agents' source ids,
the default process shape (docs/launch.md, "Ports and instances"): no process started."""

from __future__ import annotations

import tomllib

import pytest

from sitl_sim import cli as sitl_cli
from sitl_sim.config import SitlConfig
from swarm_common import portmap
from swarm_ctl import cli, config, fleet, ports
from swarm_ctl.config import ConfigError
from swarm_ctl.launch import process_shape, scenario_data
from swarm_ctl.vehicle_link import agent_source_system


def _sc(count: int, instance: int = 0):
    _, data = scenario_data("paper", count=count, instance=instance, topology="tree")
    sc = config.parse(data)
    config.check_ports(sc)
    return sc


def _block(sc) -> set[int]:
    return {p for _, _, p in ports.needed_ports(sc)} | {sc.swarm.gcs_port}


def test_swarms_up_to_30_followers_keep_todays_ports():
    """The README's and the docs' ports do not move: 14540 + i, 14580 + i, GCS 14550 (14611
    from 10 followers on), the router on 7450, instances 100 apart."""
    for count, gcs in ((3, 14550), (9, 14550), (10, 14611), (30, 14611)):
        sw = _sc(count).swarm
        assert (sw.api_port_base, sw.sitl_port_base, sw.gcs_port) == (14540, 14580, gcs)
        assert sw.zenoh_base_port == 7450
    assert _sc(30, instance=2).swarm.api_port_base == 14740
    assert max(_block(_sc(30))) == 14611 < 14540 + portmap.INSTANCE_STEP


@pytest.mark.parametrize("count", [31, 40, 127, 254])
def test_larger_swarms_take_the_wide_layout_and_their_instances_never_overlap(count):
    sc = _sc(count)
    sw = sc.swarm
    assert (sw.api_port_base, sw.sitl_port_base, sw.gcs_port) == (14540, 14800, 15100)
    blocks = [_block(_sc(count, instance=i)) for i in range(3)]
    assert len(blocks[0]) == 2 * (count + 1) + 2  # agents, SITL vehicles, router, GCS
    assert not (blocks[0] & blocks[1]) and not (blocks[1] & blocks[2])
    assert min(blocks[1]) - min(blocks[0]) == portmap.WIDE_INSTANCE_STEP
    assert max(blocks[0]) - 14540 < portmap.WIDE_INSTANCE_STEP  # within its instance's block
    # vehicle 40 (sysid 41) on its own port, 14800 + 40, beside agent 40's 14580
    assert count < 40 or (14840 in blocks[0] and 14580 in blocks[0])


def test_a_large_swarm_from_a_file_gets_the_wide_layout_too(tmp_path):
    base = tomllib.loads(config.resolve("paper").read_text())
    doc = fleet.generate(base, 60, "chain")
    del doc["swarm"]  # as a user's file of 60 followers without ports would have it
    path = tmp_path / "sixty.toml"
    path.write_text(config.dump_toml(doc))
    _, data = scenario_data(path, instance=1)
    sc = config.parse(data)
    config.check_ports(sc)
    assert (sc.swarm.api_port_base, sc.swarm.sitl_port_base) == (15540, 15800)


def test_count_stops_at_the_mavlink_limit_in_one_line(tmp_path, capsys):
    assert _sc(254).n == 254  # 255 vehicles: sysids 1..255
    assert cli.main(["simulate", "--count", "300", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "swarm-ctl: error: --count = 300: must be 1..254 followers (MAVLink system ids "
        "1..255: one per vehicle, the leader's included)"
    ]


def test_the_wide_layouts_last_instance_is_checked_against_65535():
    with pytest.raises(ConfigError, match=r"must be <= 65535"):
        _sc(100, instance=51)


def test_sitl_sim_uses_the_same_layout():
    """``sitl-sim --count 255``: vehicle i on 14800 + i sending to 14540 + i, GCS 15100,
    instances 1000 apart; 31 vehicles keep 14580 + i and instances 100 apart."""
    wide = sitl_cli.wide_ports(SitlConfig().with_overrides(count=255))
    assert (wide.api_local_port_base, wide.api_remote_port_base) == (14800, 14540)
    assert wide.gcs_remote_port == 15100 and wide.count == 255
    assert sitl_cli.with_instance(wide, 2).api_local_port_base == 16800
    narrow = sitl_cli.wide_ports(SitlConfig().with_overrides(count=31))
    assert narrow.api_local_port_base == 14580
    assert sitl_cli.with_instance(narrow, 2).api_local_port_base == 14780
    with pytest.raises(Exception, match=r"1\.\.255 vehicles"):
        SitlConfig().with_overrides(count=256)


def test_every_agent_of_255_has_a_source_system_of_its_own():
    ids = [agent_source_system(i) for i in range(255)]
    assert ids[:3] == [245, 244, 243]  # unchanged for the swarms of before
    assert sorted(ids) == list(range(1, 256))
    # never its own vehicle's sysid: the link ignores heartbeats from its own id (agent 122
    # of a 128-vehicle swarm waited 60 s for its vehicle with 245 - 122 = 123)
    assert all(ids[i] != i + 1 for i in range(255))
    with pytest.raises(ValueError):
        agent_source_system(255)


def test_the_default_shape_from_the_agents_and_the_cpus():
    """One process per CPU but one, the agents spread evenly: on one or two CPUs all in one
    process (the plain ``swarm-ctl launch --count 15`` gets the fast shape)."""
    assert process_shape(4, 2) == 4 and process_shape(16, 2) == 16 and process_shape(255, 1) == 255
    assert process_shape(16, 4) == 6  # 3 processes: 6 + 6 + 4
    assert process_shape(4, 8) == 1  # more CPUs than agents: one process each
    assert process_shape(128, 3) == 64
    with pytest.raises(ValueError):
        process_shape(0, 2)
    ap = cli.build_parser()
    assert ap.parse_args(["launch"]).agents_per_process == "auto"


def test_a_random_graph_of_254_followers_is_drawn_in_linear_time_and_reaches_everyone():
    import time

    t0 = time.process_time()
    edges, pins = fleet.graph_edges(254, "random", seed=5)
    assert time.process_time() - t0 < 0.5  # the pair loop took ~0.3 s of CPU alone here
    _, data = scenario_data("paper", count=254, topology="random", seed=5)
    sc = config.parse(data)
    assert sc.graph.unreachable() == []
    extra = len(edges) + len(pins) - 254  # beyond the spanning tree: ~1.5 per follower
    assert 254 <= extra <= 3 * 254
    assert fleet.graph_edges(254, "random", seed=5) == (edges, pins)  # seeded
