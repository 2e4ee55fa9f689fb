"""A vehicle that goes silent (its SITL killed): no command re-sends past the link's silence
timeout, and after ``stop_waiting()`` (what the agent's SIGTERM handler calls) no wait outlasts
that silence, the wait under way included. Against the scripted fake peer of ``link_testlib``
on 127.0.0.1 UDP; the fake "dies" by closing its socket."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest
from link_testlib import FakeAutopilot

from swarm_ctl.vehicle_link import LinkError, MavlinkVehicleLink

pytestmark = pytest.mark.timeout(30)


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


def test_sigterm_ends_a_long_wait_on_a_silent_vehicle():
    """The agent's path: the main thread blocked in a 30 s wait (the first tick's is 60 s),
    SIGTERM arrives, its handler calls stop_waiting(): the wait under way returns None once
    the vehicle has been silent for the silence timeout, not after its own timeout. (Python
    retries an interrupted select() with the old timeout; the link's wake-up pipe ends it.)"""
    fake = FakeAutopilot().__enter__()
    link = _link(fake, silence_timeout_s=0.5)
    old = signal.signal(signal.SIGTERM, lambda *_: link.stop_waiting())
    timer = None
    try:
        fake.__exit__(None, None, None)  # the SITL died with the launcher
        # the signal comes once the wait is under way (as it did to the agents)
        timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        t0 = time.monotonic()
        assert link.next_sample(None, 30.0) is None
        took = time.monotonic() - t0
        print(f"wait ended {took:.2f} s after it began (silence timeout 0.5 s, own timeout 30 s)")
        assert took < 20.0  # far below its own 30 s timeout (~0.5 s expected)
        assert link.vehicle_gone()
    finally:
        if timer is not None:
            timer.join()
        signal.signal(signal.SIGTERM, old)
        link.close()


def test_silence_timeout_is_checked():
    with pytest.raises(ValueError, match=r"silence_timeout_s = 0: expected > 0 or None"):
        MavlinkVehicleLink("udpin:127.0.0.1:0", silence_timeout_s=0)
