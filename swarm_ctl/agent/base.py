"""What every part of the agent shares: its errors, its tuning (the timing constants, the
clock and the controller step, injected), the tick arithmetic and its logger."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from swarm_ctl.core import controller

VIEW_PERIOD_S = 0.1  # the view report's period (simulated time): 10 Hz
CHECKPOINT_TICKS = 200  # an agent saves its learned weights every this many ticks
# real time, agents sharing a process: how long the loop waits for one agent's next sample
# before it leaves that agent to wait in a thread of its own (its vehicle late or gone) and
# flies the others on. Longer than a busy machine's scheduling delays (a late agent leaves its
# process's batch for good), far shorter than swarm.sample_timeout_s, which the mates would
# otherwise wait through tick after tick
LATE_SAMPLE_S = 0.05
# fewer followers than this in one process are stepped one by one (``step_one`` in floats is
# cheaper than one numpy batch for so few; measured in docs/scale.md, "Several agents per
# process")
BATCH_MIN_FOLLOWERS = 4

Stepper = Callable[
    [controller.ControllerState, controller.Inputs, controller.ControllerParams],
    tuple[controller.ControllerState, controller.Output],
]


@dataclass(frozen=True)
class Tuning:
    """The agent's knobs that are not the scenario's: timing constants (seconds of wall time
    unless named otherwise), the clock (monotonic seconds; the vehicle link stamps samples on
    the same clock) and the controller step (``controller.step``). Tests inject their own."""

    late_sample_s: float = LATE_SAMPLE_S
    batch_min_followers: int = BATCH_MIN_FOLLOWERS
    view_period_s: float = VIEW_PERIOD_S  # simulated time
    checkpoint_ticks: int = CHECKPOINT_TICKS
    clock: Callable[[], float] = time.monotonic
    step: Stepper = controller.step


class AgentError(RuntimeError):
    """A failure the agent cannot fly through (no vehicle, not ready by the start time...)."""


class StoppedInSetup(Exception):
    """Ctrl-C / SIGTERM arrived during the setup (between two of its steps)."""


def setup_retries(vehicles: int) -> int:
    """Command re-sends during setup for a fleet of ``vehicles`` (leader included): 3, plus
    one per two vehicles beyond four (a fleet sets up at once on few cores: docs/scale.md,
    "Start-up that scales")."""
    return 3 + max(0, vehicles - 4) // 2


def tick_of(time_boot_ms: int, dt_s: float) -> int:
    """The SITL tick index of a stamp (time_boot_ms = round(n · T · 1000))."""
    return round(time_boot_ms / (1000.0 * dt_s))


def agent_logger(agent_id: int) -> logging.Logger:
    """Agent ``agent_id``'s logger (``swarm_ctl.agent.<id>``; the agent process prints it to
    stdout, message only: ``process.console_logging``)."""
    return logging.getLogger(f"swarm_ctl.agent.{agent_id}")
