"""``swarm_common.stopping.StopOnSignal``: the stop callbacks run as the signal arrives even while
the main thread is stuck in a call that does not return on signals, and a process still alive
at the deadline ends (status 128 + signal) with a line naming where it was stuck; a process
that stops by itself is left alone. Real child processes and real signals."""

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

from swarm_common.stopping import StopOnSignal

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[2]

# the start-up case of an agent whose launcher (and router) were killed: zenoh.open of a client
# dialling a router that is not there (60 s connect timeout, as a launched agent's); Python
# cannot run a signal handler until that call returns
STUCK = """
import os, socket, sys
from swarm_common.stopping import StopOnSignal
from transports.zenoh_transport import ZenohTransport, client_config
s = socket.socket(); s.bind(("127.0.0.1", 0)); port = s.getsockname()[1]; s.close()
asked = []  # the deadline is asked again when it is up: 1 s, then 2 s (say, a vehicle came)
stopper = StopOnSignal("child", deadline_s=lambda: asked.append(1) or min(len(asked), 2.0))
stopper.install()
stopper.on_stop(lambda: os.write(1, b"stop seen\\n"))
print("opening", flush=True)
ZenohTransport("x", 1, [0], client_config([f"tcp/127.0.0.1:{port}"], connect_timeout_ms=60000))
print("opened", flush=True)
"""

CLEAN = """
from swarm_common.stopping import StopOnSignal
stopper = StopOnSignal("child", deadline_s=5.0).install()
print("waiting", flush=True)
assert stopper.event.wait(30)
print("stopped by", stopper.signum, flush=True)
"""


def _child(code: str) -> tuple[subprocess.Popen, queue.Queue[str]]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    q: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [q.put(x.strip()) for x in p.stdout], daemon=True).start()
    return p, q


def test_a_process_stuck_in_an_uninterruptible_call_ends_at_the_deadline():
    p, out = _child(STUCK)
    try:
        assert out.get(timeout=30.0) == "opening"
        p.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        # the callback ran at once, from the watching thread (the main thread is in zenoh.open)
        assert out.get(timeout=10.0) == "stop seen"
        rc = p.wait(30)
        took = time.monotonic() - t0
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    print(f"stuck child ended {took:.2f} s after SIGTERM (deadline 1 s, then 2 s; its call: 60 s)")
    assert rc == 128 + signal.SIGTERM, err
    assert "child: still running 2 s after SIGTERM, stuck in __init__ (zenoh_transport.py:" in err
    assert took < 20.0  # the deadline (2 s), not the call's 60 s
    assert out.empty()  # never "opened"


def test_a_process_that_stops_by_itself_is_left_alone():
    p, out = _child(CLEAN)
    try:
        assert out.get(timeout=30.0) == "waiting"
        p.send_signal(signal.SIGINT)
        rc = p.wait(30)
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    assert rc == 0, err
    assert out.get(timeout=5.0) == f"stopped by {int(signal.SIGINT)}"
    assert "still running" not in err


def test_deadline_is_checked():
    with pytest.raises(ValueError, match=r"deadline_s = 0: expected > 0"):
        StopOnSignal("x", deadline_s=0)
