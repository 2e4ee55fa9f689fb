"""The agent: one vehicle, one controller, neighbour state over a Transport.

Modules, one job each: ``agent`` (the ``Agent`` and the phases of its tick), ``lifecycle``
(set-up, start, teardown), ``recovery`` (the next sample; a silent or late vehicle),
``scheduler`` (the agents of one process flown together: ``fly``), ``neighbours`` (the
in-neighbours' states as inputs), ``liveness`` (who is gone, a path to the leader),
``records`` (summary, log rows, view report, checkpoints), ``state`` (the tick's values),
``base`` (errors, ``Tuning``: timing constants, clock and stepper), ``process`` (the agent
process: links, transports and agents composed for ``swarm-ctl agent``).
"""

from swarm_ctl.agent.agent import Agent
from swarm_ctl.agent.base import (
    BATCH_MIN_FOLLOWERS,
    CHECKPOINT_TICKS,
    LATE_SAMPLE_S,
    VIEW_PERIOD_S,
    AgentError,
    Tuning,
    setup_retries,
    tick_of,
)
from swarm_ctl.agent.records import (
    AGENT_LOG_COLUMNS,
    AGENT_LOG_FMT,
    AgentSummary,
    log_row,
    view_report,
)
from swarm_ctl.agent.scheduler import fly
from swarm_ctl.agent.state import TickInput, TickState

__all__ = [
    "AGENT_LOG_COLUMNS",
    "AGENT_LOG_FMT",
    "BATCH_MIN_FOLLOWERS",
    "CHECKPOINT_TICKS",
    "LATE_SAMPLE_S",
    "VIEW_PERIOD_S",
    "Agent",
    "AgentError",
    "AgentSummary",
    "TickInput",
    "TickState",
    "Tuning",
    "fly",
    "log_row",
    "setup_retries",
    "tick_of",
    "view_report",
]
