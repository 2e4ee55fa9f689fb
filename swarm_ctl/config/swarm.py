"""The ``[swarm]`` table: how a launched swarm runs (ports, Zenoh fabric and TLS, start time,
data-age limits, a degraded network), its cross-key checks, and the port ranges of a launch."""

from __future__ import annotations

import re

from swarm_common.schema import ConfigError, Field, Table, check_endpoint
from swarm_ctl.config.model import OBSERVER_COMMANDS, ZENOH_FABRICS, Scenario, SwarmConfig


def swarm_fields(name: str) -> list[Field]:
    """The [swarm] keys; ``swarm_id`` defaults to the scenario's ``name``."""
    sd = SwarmConfig()
    return [
        Field("swarm_id", str, name),
        Field("zenoh_config", str, ""),
        Field("zenoh_base_port", int, sd.zenoh_base_port, lo=1, hi=65535),
        Field("api_port_base", int, sd.api_port_base, lo=1, hi=65535),
        Field("sitl_port_base", int, sd.sitl_port_base, lo=1, hi=65535),
        Field("gcs_port", int, sd.gcs_port, lo=1, hi=65535),
        Field("start_s", float, sd.start_s, hi=3600.0, lo=0.0, lo_open=True),
        Field("max_neighbour_age_s", float, sd.max_neighbour_age_s, lo=0.0, lo_open=True),
        Field("neighbour_wait_s", float, sd.neighbour_wait_s, lo=0.0, lo_open=True),
        Field("sample_timeout_s", float, sd.sample_timeout_s, lo=0.0, lo_open=True),
        Field("setup_timeout_s", float, sd.setup_timeout_s, lo=0.0, lo_open=True),
        Field("setup_speed_factor", float, sd.setup_speed_factor, hi=100.0, lo=0.0, lo_open=True),
        Field("link_loss", float, 0.0, lo=0.0, hi=1.0),
        Field("link_delay_s", float, 0.0, lo=0.0, hi=10.0),
        Field("link_jitter_s", float, 0.0, lo=0.0, hi=10.0),
        Field("link_reorder", float, 0.0, lo=0.0, hi=1.0),
        Field("link_seed", int, 0, lo=0),
        Field("signing_secret_file", str, ""),
        Field("zenoh_tls", bool, False),
        Field("zenoh_tls_dir", str, ""),
        Field("zenoh_fabric", str, sd.zenoh_fabric, choices=ZENOH_FABRICS),
        Field("zenoh_router", str, ""),
        Field("observer_command", str, sd.observer_command, choices=OBSERVER_COMMANDS),
    ]


def read_swarm(top: Table, name: str, src: str) -> SwarmConfig:
    """The checked [swarm] table of scenario ``name`` read from file ``src``."""
    st = top.table("swarm", required=False)
    swarm = SwarmConfig(**st.read(swarm_fields(name)))
    st.done()
    check_zenoh_keys(swarm, src)
    if not re.fullmatch(r"[A-Za-z0-9_\-]+", swarm.swarm_id):
        raise ConfigError(
            f"{src}: swarm.swarm_id = {swarm.swarm_id!r}: must be letters, digits, _ or -"
        )
    return swarm


def check_zenoh_keys(swarm: SwarmConfig, src: str) -> None:
    """The [swarm] Zenoh keys together: one way to say where the agents connect, and TLS
    settings that cannot apply are an error, never ignored."""
    if swarm.zenoh_tls_dir and not swarm.zenoh_tls:
        raise ConfigError(
            f"{src}: swarm.zenoh_tls_dir = {swarm.zenoh_tls_dir!r} with swarm.zenoh_tls = "
            "false: the certificates would not be used; set swarm.zenoh_tls = true"
        )
    if swarm.zenoh_router:
        try:
            check_endpoint(swarm.zenoh_router, "swarm.zenoh_router")
        except ValueError as exc:
            raise ConfigError(f"{src}: {exc}") from None
        if swarm.zenoh_fabric != "router":
            raise ConfigError(
                f"{src}: swarm.zenoh_router = {swarm.zenoh_router!r} with swarm.zenoh_fabric = "
                f"{swarm.zenoh_fabric!r}: a router endpoint needs swarm.zenoh_fabric = 'router'"
            )
        if swarm.zenoh_config:
            raise ConfigError(
                f"{src}: swarm.zenoh_router and swarm.zenoh_config = {swarm.zenoh_config!r}: "
                "give one (the config file's connect endpoints name the router)"
            )
        proto = swarm.zenoh_router.split("/", 1)[0]
        if (proto == "tls") != swarm.zenoh_tls:
            want = "tls/" if swarm.zenoh_tls else "tcp/"
            raise ConfigError(
                f"{src}: swarm.zenoh_router = {swarm.zenoh_router!r}: must be {want}HOST:PORT "
                f"with swarm.zenoh_tls = {str(swarm.zenoh_tls).lower()}"
            )
    if swarm.zenoh_config and swarm.zenoh_fabric == "router":
        raise ConfigError(
            f"{src}: swarm.zenoh_fabric = 'router' with swarm.zenoh_config = "
            f"{swarm.zenoh_config!r}: the config file decides the fabric; leave "
            "swarm.zenoh_fabric at 'mesh' or give swarm.zenoh_router instead of the file"
        )


def check_ports(sc: Scenario) -> None:
    """The [swarm] port ranges of a launched swarm must fit in 1..65535 and not overlap
    (checked when a swarm is launched, not for the in-process simulation)."""
    src, swarm = sc.source, sc.swarm
    n_agents = sc.n + 1
    ranges = {
        "swarm.api_port_base": (swarm.api_port_base, n_agents),
        "swarm.sitl_port_base": (swarm.sitl_port_base, n_agents),
        # the mesh: agent i listens on base + i; a star: the launched router on base only
        "swarm.zenoh_base_port": (
            swarm.zenoh_base_port,
            1 if swarm.zenoh_fabric == "router" else n_agents,
        ),
        "swarm.gcs_port": (swarm.gcs_port, 1),
    }
    names = list(ranges)
    for a_i, a in enumerate(names):
        if ranges[a][0] + ranges[a][1] - 1 > 65535:
            raise ConfigError(
                f"{src}: {a} = {ranges[a][0]}: ports up to {a} + {n_agents - 1} must be <= 65535"
            )
        for b in names[a_i + 1 :]:
            (p0, c0), (p1, c1) = ranges[a], ranges[b]
            if p0 < p1 + c1 and p1 < p0 + c0:
                raise ConfigError(
                    f"{src}: {a} = {p0} and {b} = {p1}: port ranges overlap "
                    f"({n_agents} agents need {a} .. {p0 + c0 - 1}, {b} .. {p1 + c1 - 1})"
                )
