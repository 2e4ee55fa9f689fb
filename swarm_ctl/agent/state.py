"""The values one agent carries through a tick and from tick to tick.

Poses are the paper frame (x east m, y north m, θ rad ccw from east), commands (v m/s,
w rad/s); the tick works in Python floats (a numpy scalar per element costs µs).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

from swarm_ctl.core import controller
from swarm_ctl.link.common import VehicleSample

if TYPE_CHECKING:
    from swarm_ctl.agent.scheduler import Batch

Pose = tuple[float, float, float]
Command = tuple[float, float]


class TickInput(NamedTuple):
    """This tick's step, in the formation frame (X − δ): own pose, the in-neighbours' poses,
    their last nominal commands and weights a_ij (0: missing this tick), and whether to hold
    (no usable neighbour, or cut off from the leader). ``controller.Inputs`` as floats."""

    pose: Pose
    nbr_pose: list[Pose]
    nbr_u: list[Command]
    weights: list[float]
    hold: bool


@dataclass(slots=True)
class TickState:
    """One agent's loop variables: this tick's values, carried between its phases, and the
    few carried to the next tick (the last commands, where its controller state lives)."""

    s: VehicleSample  # the vehicle sample of this tick
    n: int = 0  # SITL tick
    k: int = 0  # ticks since the common start
    pose: Pose = (0.0, 0.0, 0.0)
    flags: int = 0
    lost: str | None = None  # the vehicle's own mode while out of velocity control
    inp: TickInput | None = None  # this tick's step, if it takes one
    out: controller.Output | None = None
    row: int = 0  # its row in ``batch`` and in ``out``
    n_missing: int = 0
    max_age: float = 0.0
    ages_txt: str = ""  # "j:age_s" per in-neighbour joined by ";" ("j:-": never heard)
    latency: float = 0.0  # s from the sample's arrival to the setpoint's send
    # this tick's applied and nominal commands, and the last tick's (floats: tuples or the
    # lists of an output row's ``tolist()``)
    u_app: Sequence[float] = (0.0, 0.0)
    u_nom: Sequence[float] = (0.0, 0.0)
    u_last: Sequence[float] = (0.0, 0.0)
    u_nom_last: Sequence[float] = (0.0, 0.0)
    st: controller.ControllerState | None = None  # stepped alone (None: in a batch, or unborn)
    batch: Batch | None = None
    done: bool = False
    recovering: bool = False  # its vehicle recovered or waited for in a thread of its own
    # the separation layer this tick (agent.separation): ‖Δu‖ and its outcome bits
    safety_du: float = 0.0
    safety_code: int = 0
    error: BaseException | None = None  # what ended that thread, for the loop to raise

    def detach(self) -> None:
        """Take this agent's controller state out of its process's batch (it is about to be
        restarted, or it skips a step the others take); it is stepped alone from now on."""
        if self.batch is not None:
            self.st = self.batch.remove(self)

    def state(self) -> controller.ControllerState | None:
        """This agent's controller state as a batch of one (a view of its batch's row)."""
        return self.st if self.batch is None else self.batch.row_state(self)
