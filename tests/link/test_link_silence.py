"""A vehicle that goes silent (its SITL killed): no command re-sends past the link's silence
timeout, and after ``stop_waiting()`` (what the agent's SIGTERM handler calls) no wait outlasts
that silence, the wait under way included. Against the scripted fake peer of ``link_testlib``
on 127.0.0.1 UDP; the fake "dies" by closing its socket."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from link_testlib import FakeAutopilot

from swarm_ctl.vehicle_link import LinkError, MavlinkVehicleLink

pytestmark = pytest.mark.timeout(30)

REPO = Path(__file__).resolve().parents[2]


def _link(fake: FakeAutopilot, **kw) -> MavlinkVehicleLink:
    link = MavlinkVehicleLink(fake.url(), **kw)
    link.connect(timeout_s=5.0)
    return link


def _until(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)  # polling the link's state from the test thread, bounded
    return True


def test_a_command_is_not_re_sent_to_a_vehicle_silent_for_the_silence_timeout():
    """A retry budget of 51 attempts x 0.2 s against a vehicle that just died: the link stops
    re-sending once the vehicle has been silent for 0.6 s. Every attempt lasts at least its
    ack timeout, so at most ceil(0.6 / 0.2) + 1 attempts fit, however loaded the machine."""
    fake = FakeAutopilot().__enter__()
    link = _link(fake, ack_timeout_s=0.2, retries=50, silence_timeout_s=0.6)
    try:
        fake.__exit__(None, None, None)  # the vehicle is gone
        with pytest.raises(LinkError, match=r"not re-sent: the vehicle has been silent for") as e:
            link.arm()
        assert link.stats["commands"] <= 4, link.stats
        assert link.stats["gave_up_silent"] == 1
        assert "MAV_CMD_COMPONENT_ARM_DISARM: no COMMAND_ACK from sysid 1" in str(e.value)
    finally:
        link.close()


def test_without_a_silence_timeout_every_retry_is_spent():
    """The negative control: no silence timeout, the same dead vehicle gets every attempt."""
    fake = FakeAutopilot().__enter__()
    link = _link(fake, ack_timeout_s=0.1, retries=5)
    try:
        fake.__exit__(None, None, None)
        with pytest.raises(LinkError, match=r"after 6 attempts of 0.1 s"):
            link.arm()
        assert link.stats["commands"] == 6 and link.stats["gave_up_silent"] == 0
    finally:
        link.close()


def test_a_live_vehicle_is_still_waited_for_after_stop_waiting():
    """stop_waiting() shortens nothing while the vehicle talks: a 30 s wait for a sample that
    never comes (the fake sends heartbeats only) is still under way after the vehicle kept
    talking for 3 silence timeouts past the stop; once the vehicle dies it ends within one."""
    fake = FakeAutopilot().__enter__()
    link = _link(fake, silence_timeout_s=0.3)
    got: list = []
    waiter = threading.Thread(target=lambda: got.append(link.next_sample(None, 30.0)))
    try:
        waiter.start()
        t_stop = time.monotonic()
        link.stop_waiting()
        # the vehicle heard well after the stop + its silence timeout: a live vehicle
        assert _until(lambda: time.monotonic() - link.silent_for_s() > t_stop + 0.9, 10.0)
        assert waiter.is_alive(), "the wait ended although the vehicle kept talking"
        fake.__exit__(None, None, None)
        waiter.join(10.0)  # 30 s without the stop
        assert not waiter.is_alive() and got == [None]
    finally:
        fake.__exit__(None, None, None)
        link.close()
        waiter.join(5.0)


# the agent's wiring (swarm_ctl.agent.process): StopOnSignal's thread calls stop_waiting()
AGENT_LIKE = """
import sys, time
from swarm_common.stopping import StopOnSignal
from swarm_ctl.vehicle_link import MavlinkVehicleLink
stopper = StopOnSignal("child", deadline_s=25.0).install()
link = MavlinkVehicleLink(sys.argv[1], silence_timeout_s=0.5)
stopper.on_stop(link.stop_waiting)
link.connect(timeout_s=10.0)
print("waiting", flush=True)
t0 = time.monotonic()
s = link.next_sample(None, 30.0)
print(f"{s} after {time.monotonic() - t0:.2f} s, gone {link.vehicle_gone()}", flush=True)
"""


def test_sigterm_ends_a_long_wait_on_a_silent_vehicle():
    """The agent's path, in a child process: its main thread blocked in a 30 s wait (the first
    tick's is 60 s), the vehicle dies, SIGTERM arrives: the wait under way returns None once
    the vehicle has been silent for the silence timeout, not after its own timeout. (Python
    retries an interrupted select() with the old timeout: the link's wake-up pipe ends it.)"""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with FakeAutopilot() as fake:
        p = subprocess.Popen([sys.executable, "-c", AGENT_LIKE, fake.url()],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
        try:
            assert p.stdout.readline().strip() == "waiting"
            fake.__exit__(None, None, None)  # the SITL died with the launcher
            p.send_signal(signal.SIGTERM)
            out, err = p.communicate(timeout=25)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(10)
    print(f"child: {out.strip()}")
    assert p.returncode == 0, err
    got, _, took = out.strip().partition(" after ")
    assert got == "None" and took.endswith(" s, gone True"), out
    assert float(took.split()[0]) < 20.0  # far below its own 30 s (~0.5 s after the signal)


def test_silence_timeout_is_checked():
    with pytest.raises(ValueError, match=r"silence_timeout_s = 0: expected > 0 or None"):
        MavlinkVehicleLink("udpin:127.0.0.1:0", silence_timeout_s=0)
