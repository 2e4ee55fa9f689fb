"""See the swarm: a local web page of a running swarm (live) or of a finished run (replay).

- ``swarm-ctl launch --view`` starts ``swarm-ctl view --run-dir RUN`` beside the swarm;
- ``swarm-ctl view [--config C] [--swarm-id ID] [--connect ENDPOINT]`` attaches to a running
  swarm (its agents' Zenoh listeners, or a router's endpoint);
- ``swarm-ctl view RUN_DIR`` replays a finished run with a time slider.

The page is a Bokeh server document (``page``) drawn from a ``ViewModel`` (``model``) that
the feeds fill (``live``: Zenoh + plant log; ``replay``: the run's CSVs). See docs/view.md.
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import cast

from swarm_ctl.config import ConfigError, Scenario

__all__ = ["live_scenario", "serve_live", "serve_replay"]


def _serve(model, port: int, closers=()) -> int:
    from swarm_ctl.view.server import ViewServer, announce

    try:
        srv = ViewServer(model, port)
    except OSError as exc:
        raise ConfigError(f"--view-port = {port}: cannot listen on 127.0.0.1: {exc}") from None

    def on_signal(signum, frame):
        srv.stop_from_signal()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        srv.run(on_ready=announce)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for c in closers:
            c.close()
    return 0


def serve_replay(run_dir: str | Path, port: int = 0, cfg: str | Path | None = None) -> int:
    """Serve the replay page of a finished run until interrupted (``cfg``: the scenario of a
    run directory that has no scenario.toml, e.g. from ``simulate``)."""
    from swarm_ctl.view.replay import load_run

    return _serve(load_run(run_dir, cfg), port)


def live_scenario(
    cfg: str | Path | None,
    run_dir: Path | None,
    swarm_id: str | None = None,
    port_offset: int = 0,
    instance: int = 0,
) -> Scenario:
    """The scenario a live view joins: ``run_dir/scenario.toml`` (which holds the ports the run
    flew on), else ``cfg`` moved by ``port_offset`` and by launch's ``--instance`` (whose step
    depends on the swarm's size: swarm_common.portmap)."""
    import tomllib

    from swarm_ctl import config
    from swarm_ctl.ports import data_vehicles, instance_offset, shifted

    if run_dir is not None:
        if port_offset or instance:
            raise ConfigError(
                f"--run-dir {run_dir} with --port-offset/--instance: the run's scenario.toml "
                "already holds the ports it flew on (give one or the other)"
            )
        src = Path(run_dir) / "scenario.toml"
        if not src.exists():
            raise ConfigError(f"--run-dir {run_dir}: no scenario.toml (not a run directory)")
    else:
        src = config.resolve(cfg)
    with open(src, "rb") as fh:
        data = tomllib.load(fh)
    if swarm_id is not None:
        data = config.merge(data, {"swarm": {"swarm_id": swarm_id}})
    offset = port_offset + instance_offset(instance, data_vehicles(data))
    sc = config.parse(shifted(data, offset), str(src))
    return sc


def serve_live(
    cfg: str | Path | None = None,
    *,
    run_dir: Path | None = None,
    swarm_id: str | None = None,
    port_offset: int = 0,
    instance: int = 0,
    connect: list[str] | None = None,
    zenoh_config: str | None = None,
    port: int = 0,
) -> int:
    """Serve the live page of a running swarm until interrupted.

    The scenario (agents, graph, ports, swarm id) comes from ``run_dir/scenario.toml`` when a
    run directory is given (then its ``sitl/plant.csv`` also gives the injected d), else from
    ``cfg`` (default the paper's). Zenoh: ``connect`` endpoints (e.g. a router's
    ``tcp/10.0.0.1:7447``), else ``zenoh_config`` (JSON5, used as it is), else the scenario's
    ``swarm.zenoh_config``, else its router, else the local agents' listeners
    (``zenoh_base_port + i``); the ports as ``live_scenario`` finds them. A swarm with
    ``swarm.zenoh_tls`` is joined over mutual TLS with the viewer's certificate (``viewer.crt`` in ``swarm.zenoh_tls_dir``), which the swarm's
    ACL lets read every key and write none."""
    from swarm_ctl.view.live import PlantTail, ZenohFeed, agent_endpoints, viewer_config
    from swarm_ctl.view.model import ViewModel

    sc = live_scenario(cfg, run_dir, swarm_id, port_offset, instance)
    sw = sc.swarm
    if connect:
        zconf, what = viewer_config(endpoints=connect), "--connect"
    elif zenoh_config:
        zconf, what = viewer_config(config_file=zenoh_config), None  # the user's own, as is
    elif sw.zenoh_config:
        zconf, what = viewer_config(config_file=sw.zenoh_config), "swarm.zenoh_config"
    elif sw.zenoh_fabric == "router":  # a star: the router forwards every agent's keys
        from swarm_ctl.fabric import router_endpoint

        star = cast(str, router_endpoint(sc))  # a star (no zenoh_config): never None
        zconf, what = viewer_config(endpoints=[star]), "the router"
    else:
        proto = "tls" if sw.zenoh_tls else "tcp"
        eps = agent_endpoints(sw.zenoh_base_port, sc.n + 1, proto=proto)
        zconf, what = viewer_config(endpoints=eps), "the agents"
    if sw.zenoh_tls and what is not None:
        from swarm_ctl.fabric import viewer_tls
        from transports.zenoh_security import with_tls

        try:
            zconf = with_tls(zconf, viewer_tls(sc), what)
        except ValueError as exc:
            raise ConfigError(f"{sc.source}: swarm.zenoh_tls = true: {exc}") from None
    model = ViewModel.for_scenario(sc, mode="live")
    closers: list[ZenohFeed | PlantTail] = []
    try:
        closers.append(ZenohFeed(model, zconf))
        if run_dir is not None:
            closers.append(PlantTail(model, Path(run_dir) / "sitl" / "plant.csv"))
    except BaseException:
        for c in closers:
            c.close()
        raise
    rc = _serve(model, port, closers)
    print(received_line(model), flush=True)
    return rc


def received_line(model) -> str:
    """What a live view got, printed when it stops: ``view: received S states from agents
    0, 1, … and R view reports; D dropped`` (none from an agent: its data never reached the
    view, e.g. a firewall or an ACL)."""
    with model.lock:
        agents = ", ".join(str(a) for a in sorted(model.latest)) or "none"
        return (f"view: received {model.received} states from agents {agents} and "
                f"{model.aux_received} view reports; {model.dropped} dropped")  # fmt: skip
