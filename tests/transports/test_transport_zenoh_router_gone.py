"""A Zenoh client whose router was killed (what a launcher killed with SIGKILL leaves to its
agents): its neighbour waits, a publish and the close all return, and the process exits on
SIGTERM. Real processes: the router (``python -m transports.router``) and an agent-like
client, on 127.0.0.1 with multicast scouting off (``client_config``)."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from transport_testutil import free_base_port, unique_swarm_id

from transports.zenoh_transport import ZenohTransport, client_config

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[2]

# the agent's shape: a SIGTERM handler that sets an event, bounded neighbour waits, a publish
# per tick, the transport closed on the way out, then the agent's exit (exit_process: no
# interpreter finalization, where a Zenoh thread calling into Python aborted the process)
CLIENT = """
import signal, sys, threading, time
from transports import StateMsg
from transports.zenoh_transport import ZenohTransport, client_config
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
tr = ZenohTransport(sys.argv[1], 1, [0], client_config([sys.argv[2]]))
try:
    print("opened", flush=True)
    tick = 0
    while not stop.is_set():
        tick += 1
        tr.publish(StateMsg(1, tick, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0))
        tr.wait_for_tick(tick, 0.2)
finally:
    t0 = time.monotonic()
    tr.close()
    print(f"closed in {time.monotonic() - t0:.3f} s, error {tr.close_error!r}", flush=True)
from swarm_common.stopping import exit_process
exit_process(0)  # as the agent's and the router's processes end
"""


def _lines(p: subprocess.Popen) -> queue.Queue[str]:
    q: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [q.put(x.strip()) for x in p.stdout], daemon=True).start()
    return q


def test_a_client_whose_router_was_killed_closes_and_exits_on_sigterm() -> None:
    endpoint = f"tcp/127.0.0.1:{free_base_port(1)}"
    swarm = unique_swarm_id()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    router = subprocess.Popen([sys.executable, "-m", "transports.router", "--listen", endpoint],
                              stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
    client = None
    try:
        assert _lines(router).get(timeout=20.0).endswith(" up")
        client = subprocess.Popen([sys.executable, "-c", CLIENT, swarm, endpoint],
                                  stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
        out = _lines(client)
        assert out.get(timeout=20.0) == "opened"
        with ZenohTransport(swarm, 0, [1], client_config([endpoint])) as me:
            assert me.wait_for_peers([1], 20.0) == {1}
            router.kill()  # SIGKILL: no goodbye to its clients
            router.wait(10)
            # premise: the router is gone from the sessions' view (the client's token with it)
            deadline = time.monotonic() + 10.0
            while 1 in me.alive() and time.monotonic() < deadline:
                time.sleep(0.01)  # polling the liveliness view, bounded
            assert 1 not in me.alive()
            client.send_signal(signal.SIGTERM)
            assert client.wait(20) == 0
        closed = out.get(timeout=5.0)
        print(f"client with its router killed: {closed}")
        assert closed.startswith("closed in ") and closed.endswith("error None"), closed
    finally:
        for p in (router, client):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
