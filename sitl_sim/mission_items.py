"""Mission items as the vehicle stores them, and the MAVLink commands its AUTO mode knows
(sitl_sim.mission: the protocol; sitl_sim.mission_auto: the execution)."""

from __future__ import annotations

from dataclasses import dataclass

from sitl_sim.mav import M

MISSION, FENCE, RALLY = 0, 1, 2
_NAV_TAKEOFF, _NAV_WAYPOINT, _NAV_LAND, _NAV_RTL = 22, 16, 21, 20
_DO_CHANGE_SPEED = 178
_AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)


@dataclass(frozen=True)
class Item:
    """One stored mission item (MISSION_ITEM_INT fields; x, y = lat, lon in 1e-7 degrees)."""

    frame: int
    command: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float

    def message(self, seq: int, tgt: tuple[int, int], mtype: int, as_int: bool, current: int):
        if as_int:
            return M.MAVLink_mission_item_int_message(
                *tgt, seq, self.frame, self.command, current, self.autocontinue,
                *self.params, self.x, self.y, self.z, mtype,
            )  # fmt: skip
        return M.MAVLink_mission_item_message(
            *tgt, seq, self.frame, self.command, current, self.autocontinue,
            *self.params, self.x / 1e7, self.y / 1e7, self.z, mtype,
        )  # fmt: skip


def item_from(m) -> Item:
    """A MISSION_ITEM or MISSION_ITEM_INT as an Item (float lat/lon scaled to 1e-7 degrees)."""
    if m.get_type() == "MISSION_ITEM_INT":
        x, y = int(m.x), int(m.y)
    else:
        x, y = round(m.x * 1e7), round(m.y * 1e7)
    return Item(
        m.frame, m.command, m.autocontinue, (m.param1, m.param2, m.param3, m.param4), x, y, m.z
    )
