"""An ``Agent`` built from fakes through its seams: a vehicle link that is only what the
test needs, the in-memory transport, and the clock of ``Tuning``."""

from __future__ import annotations

import math
import time

import pytest

from swarm_ctl import config
from swarm_ctl.agent import Agent, AgentError, Tuning
from transports import MemoryBus, MemoryTransport


class SilentVehicle:
    """A vehicle that never sends a sample (answers at once: the wait is the agent's)."""

    def __init__(self) -> None:
        self.asked = 0

    def next_sample(self, after_ms, timeout_s):
        self.asked += 1
        return None


def test_the_start_wait_runs_on_the_injected_clock():
    """The wait for the start sample gives up after swarm.setup_timeout_s of the agent's
    clock: a clock that advances 1 s per reading ends it after that many readings, in no
    wall time, with the error the launcher prints."""
    sc = config.load(None)
    now = [0.0]

    def clock() -> float:
        now[0] += 1.0
        return now[0]

    vehicle = SilentVehicle()
    tr = MemoryTransport(MemoryBus(), 1, [0])
    agent = Agent(sc, 1, vehicle, tr, tuning=Tuning(clock=clock))  # type: ignore[arg-type]
    t0 = time.monotonic()
    with pytest.raises(AgentError, match="agent 1: no telemetry reached t = "):
        agent.wait_for_start()
    assert time.monotonic() - t0 < 5.0  # not the 60 s of a real clock
    # one reading sets the deadline, one per unanswered request follows until it has passed
    assert vehicle.asked == math.floor(sc.swarm.setup_timeout_s) + 1
    # negative control: a stopped agent returns at once, without asking the vehicle
    agent.stop.set()
    assert (
        agent.wait_for_start() is None and vehicle.asked == math.floor(sc.swarm.setup_timeout_s) + 1
    )
    tr.close()
