"""The agent process (``swarm-ctl agent CONFIG --id I``): one process flying one agent or
several (``--id 1-4``), each with its own vehicle link and its own Zenoh transport (identity,
keys, logs), one loop for all (``scheduler.fly``).

Composition only: the scenario loaded, per agent a ``MavlinkVehicleLink`` (its host's
address in a swarm split over hosts, else 127.0.0.1; ``--vehicle URL`` for a real
autopilot), a Zenoh transport (mesh, star over a router, or a config file; TLS + ACL with
each: ``fabric``), a process-mate's states handed over in memory (``transports.local``),
optionally a degraded network; SIGTERM / SIGINT stop the agents (hold, land) and end the
process by a deadline whatever it is stuck in (docs/shutdown.md). Console: each agent's
logger on stdout, the process's fatal error on stderr (``console_logging``).
"""

from __future__ import annotations

import logging
import os
import sys
from contextlib import ExitStack
from dataclasses import asdict
from pathlib import Path

from swarm_common import keys
from swarm_common.stopping import STOP_DEADLINE_S, StopOnSignal
from swarm_ctl import config, fabric
from swarm_ctl.agent.agent import Agent
from swarm_ctl.agent.base import AgentError, agent_logger
from swarm_ctl.agent.records import AgentSummary
from swarm_ctl.agent.scheduler import fly
from swarm_ctl.agent.separation import watch_set
from swarm_ctl.config import ConfigError, Scenario
from swarm_ctl.hosts import agent_address
from swarm_ctl.vehicle_link import LinkError, MavlinkVehicleLink, agent_source_system
from transports import Transport, make_transport
from transports.local import LocalExchange, SplitTransport

AGENT_UNCONNECTED_STOP_S = 5.0  # an agent stopped before it reached its vehicle ends by then


def console_logging() -> None:
    """The agent loggers (``swarm_ctl.agent.*``) on the console, message only: below ERROR on
    stdout (flushed per line), ERROR and above on stderr. Idempotent."""
    log = logging.getLogger("swarm_ctl.agent")
    if log.handlers:
        return
    out = logging.StreamHandler(sys.stdout)
    out.addFilter(lambda record: record.levelno < logging.ERROR)
    err = logging.StreamHandler(sys.stderr)
    err.setLevel(logging.ERROR)
    for handler in (out, err):
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False


def parse_ids(text: str, n: int, name: str = "--id") -> list[int]:
    """Agent ids from ``3``, ``1,2,5`` or ``1-4`` (0 = leader, 1..n followers)."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            ids += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError:
        raise ConfigError(
            f"{name} = {text!r}: give an id, a list (1,2,5) or a range (1-4)"
        ) from None
    if any(not 0 <= i <= n for i in ids):
        raise ConfigError(f"{name} = {text}: must be 0 (leader) .. {n}")
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{name} = {text}: an agent listed twice")
    return ids


def _signing_secret(sc: Scenario) -> bytes | None:
    path = sc.swarm.signing_secret_file
    if not path:
        return None
    try:
        return keys.load_secret(path)
    except (keys.SigningKeyError, OSError) as exc:
        raise ConfigError(f"swarm.signing_secret_file: {exc}") from None


def _open_link(
    sc: Scenario, agent_id: int, vehicle_url: str | None, realtime: bool, secret: bytes | None
) -> MavlinkVehicleLink:
    """Agent ``agent_id``'s vehicle link (its signing key derived from the swarm's secret)."""
    sw = sc.swarm
    key = None if secret is None else keys.vehicle_key(secret, agent_id + 1)
    url = vehicle_url or f"udpin:{agent_address(sc, agent_id)}:{sw.api_port_base + agent_id}"
    # a real autopilot (and the real-time SITL) stamps ATTITUDE and LOCAL_POSITION_NED
    # apart; a vehicle silent for sample_timeout_s is taken for gone (the control loop's
    # own rule)
    return MavlinkVehicleLink(
        url,
        target_system=agent_id + 1 if vehicle_url is None else None,
        source_system=agent_source_system(agent_id),
        pair_tolerance_ms=20 if realtime else 0,
        signing_key=key,
        silence_timeout_s=sw.sample_timeout_s or None,
    )


def _open_transport(
    stack: ExitStack,
    sc: Scenario,
    agent_id: int,
    ids: list[int],
    exchange: LocalExchange | None,
    rejoin: bool,
) -> Transport:
    """Agent ``agent_id``'s transport, closed with ``stack``."""
    sw = sc.swarm
    in_nb = [j for j, _ in sc.graph.in_neighbours(agent_id)] if agent_id > 0 else []
    # a process-mate's states are handed over in memory (transports.local); over a
    # degraded network (an experiment) every state takes the network's path
    local = [j for j in in_nb if j in ids] if exchange is not None else []
    in_nb = [j for j in in_nb if j not in local]
    # the separation layer's other vehicles (every one: separation.watch_set), a
    # process-mate's in memory too
    watch = watch_set(sc, agent_id)
    watch_local = {j for j in watch if j in ids} if exchange is not None else set()
    # the mesh, a star over a router, or a Zenoh config file; TLS + ACL with each
    # (fabric.py); a restarted agent is declared alive only once it flies (announce)
    tr: Transport = stack.enter_context(
        make_transport(
            "zenoh",
            swarm_id=sw.swarm_id,
            agent_id=agent_id,
            in_neighbours=in_nb,
            config=fabric.agent_config(sc, agent_id),
            announce=not rejoin,
            watch=watch - watch_local,
            elsewhere=set(local) | watch_local,
        )
    )
    if exchange is not None:
        # an agent whose out-neighbours (and watchers) all fly here publishes remotely (for
        # monitors) once its setpoint is out, not inside the tick
        readers = set(sc.graph.out_neighbours(agent_id))
        readers |= {j for j in range(1, sc.n + 1) if agent_id in watch_set(sc, j)}
        outside = any(j not in ids for j in readers)
        tr = SplitTransport(tr, exchange, local, remote_readers=outside, watch_local=watch_local)
        stack.callback(tr.close)
    if sw.degraded:  # an experiment on a bad network (closing it closes the inner one too)
        tr = make_transport(
            "degraded",
            inner=tr,
            loss_prob=sw.link_loss,
            delay_s=sw.link_delay_s,
            jitter_s=sw.link_jitter_s,
            reorder_prob=sw.link_reorder,
            seed=sw.link_seed * 1000 + agent_id,
        )
    return tr


def _fly(agents: list[Agent], first_id: int) -> list[AgentSummary]:
    prof_dir = os.environ.get("SWARM_CTL_PROFILE_DIR")  # developer aid: cProfile dumps
    if not prof_dir:
        return fly(agents)
    import cProfile

    with cProfile.Profile() as prof:
        summaries = fly(agents)
    prof.dump_stats(Path(prof_dir) / f"agent{first_id}.prof")
    return summaries


def _summary_json(agent: Agent, summary: AgentSummary) -> dict:
    """``agent<I>.json``: the summary with the transport's and the link's counters."""
    d = asdict(summary)
    d["transport"] = {"received": agent.tr.stats.received, "dropped": agent.tr.stats.dropped}
    d["link"] = dict(agent.link.stats)
    # in-neighbours in this process: their states handed over in memory
    d["in_process_neighbours"] = sorted(agent.tr.local_neighbours)
    if agent.separation is not None:
        d["safety"] = agent.separation.summary_dict()
    return d


def run_agents(
    cfg: str,
    agent_ids: int | str,
    vehicle_url: str | None,
    run_dir: Path | None,
    realtime: bool,
    rejoin: bool = False,
) -> int:
    """Fly agents ``agent_ids`` (``3``, ``1,2,5``, ``1-4``) of scenario ``cfg`` in this
    process; write ``agent<I>.json`` in ``run_dir``. Exit status: 0 flown, 1 an agent or
    link failed (said on stderr). Raises ConfigError for a bad scenario or option."""
    console_logging()
    sc = config.load(cfg)
    ids = parse_ids(str(agent_ids), sc.n)
    if vehicle_url is not None and len(ids) > 1:
        raise ConfigError("--vehicle: one connection string is for one agent (--id I)")
    secret = _signing_secret(sc)
    links: list[MavlinkVehicleLink] = []
    name = f"agent {ids[0]}" if len(ids) == 1 else f"agents {','.join(map(str, ids))}"

    def stop_deadline_s() -> float:
        # an agent that has not reached its vehicle has nothing to hold or land: it only
        # closes its transport (milliseconds); one that has gets the launcher's grace
        connected = any(link.autopilot is not None for link in links)
        return STOP_DEADLINE_S if connected else AGENT_UNCONNECTED_STOP_S

    stopper = StopOnSignal(name, deadline_s=stop_deadline_s).install()
    exchange = LocalExchange() if len(ids) > 1 and not sc.swarm.degraded else None
    agents: list[Agent] = []
    try:
        with ExitStack() as stack:
            for agent_id in ids:
                link = _open_link(sc, agent_id, vehicle_url, realtime, secret)
                links.append(link)
                stack.callback(link.close)
                # the vehicle may be gone with whoever sent the signal (a launcher killed
                # with SIGKILL takes the SITL along): from then on no wait outlasts its
                # silence timeout
                stopper.on_stop(link.stop_waiting)
                tr = _open_transport(stack, sc, agent_id, ids, exchange, rejoin)
                agents.append(
                    Agent(
                        sc,
                        agent_id,
                        link,
                        tr,
                        realtime=realtime,
                        log_dir=run_dir,
                        stop=stopper.event,
                        rejoin=rejoin,
                    )
                )
            summaries = _fly(agents, ids[0])
            summary_d = [_summary_json(a, s) for a, s in zip(agents, summaries, strict=True)]
    except (AgentError, LinkError) as exc:
        logging.getLogger("swarm_ctl.agent").error(f"{name}: error: {exc}")
        return 1
    if run_dir is not None:
        from swarm_ctl.report import write_json

        for agent_id, d in zip(ids, summary_d, strict=True):
            write_json(d, run_dir / f"agent{agent_id}.json")  # atomic: never half a file
    for agent_id, summary in zip(ids, summaries, strict=True):
        agent_logger(agent_id).info(
            f"agent {agent_id}: {summary.steps} steps, missing-neighbour ticks "
            f"{summary.missing_neighbour_ticks}, latency p50 {summary.latency_p50_s * 1e3:.2f} ms"
        )
    return 0
