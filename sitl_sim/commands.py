"""MAVLink commands of one simulated autopilot (a mixin of ``SimVehicle``).

COMMAND_LONG and COMMAND_INT are dispatched by ``_command`` to one ``_cmd_<name>`` per
MAV_CMD (``_COMMANDS``), each answering with its MAV_RESULT (the COMMAND_ACK) and any messages
it adds; SET_MODE is answered with a COMMAND_ACK too. What the commands do to modes and arming
lives in ``sitl_sim.modes``, to targets in ``sitl_sim.guidance``, to missions in
``sitl_sim.mission``; ``COMMAND_HANDLERS`` joins ``sitl_sim.handlers.HANDLERS`` in
``sitl_sim.autopilot``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from sitl_sim.maintenance import MAINTENANCE_COMMANDS
from sitl_sim.mav import M, Message, finite_int
from sitl_sim.personality import ACCEPTED, DENIED, FAILED, UNSUPPORTED
from sitl_sim.streams import ID_TO_NAME, STREAMABLE

if TYPE_CHECKING:
    from sitl_sim.handlers import Handler
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object

# COMMAND_LONG / COMMAND_INT param1..param7 (COMMAND_INT's x, y as lat, lon in degrees)
CommandParams = tuple[float, float, float, float, float, float, float]


class Commands(_Vehicle):
    """Command handlers; expects the state attributes of ``sitl_sim.autopilot.SimVehicle``."""

    def _on_command_long(self, m: Message, link: str) -> list[Message]:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        return self._command(m, m.command, params, link)

    def _on_command_int(self, m: Message, link: str) -> list[Message]:
        # x, y are lat, lon in 1e-7 degrees where a command takes a position (DO_REPOSITION)
        params = (m.param1, m.param2, m.param3, m.param4, m.x / 1e7, m.y / 1e7, m.z)
        return self._command(m, m.command, params, link)

    def _command(self, m: Message, command: int, p: CommandParams, link: str) -> list[Message]:
        self.counters["commands"] += 1
        extra: list[Message] = []
        handler = _COMMANDS.get(command)
        result = UNSUPPORTED if handler is None else handler(self, p, link, extra)
        if result != ACCEPTED:
            self.counters["commands_refused"] += 1
        ack = M.MAVLink_command_ack_message(
            command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
        )
        return [ack, *extra]

    def _on_set_mode(self, m: Message, link: str) -> list[Message]:
        if not m.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = DENIED
        else:
            result = self._set_mode(self.p.mode_from_custom(m.custom_mode))
        if result != ACCEPTED:
            self.counters["commands_refused"] += 1
        return [
            M.MAVLink_command_ack_message(
                self.p.set_mode_ack_command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        ]

    # ------------------------------------------------------------------ commands
    def _cmd_arm(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        return self._arm_disarm(p[0], p[1])

    def _cmd_set_mode(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        return self._do_set_mode(p[0], p[1], p[2])

    def _cmd_takeoff(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        return self._takeoff(p[6])

    def _cmd_land(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        return self._set_mode(self.p.land_mode)

    def _cmd_rtl(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        return self._set_mode(self.p.rtl_mode)

    def _cmd_set_interval(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        name = ID_TO_NAME.get(finite_int(p[0]))
        interval_us = finite_int(p[1])
        if name not in STREAMABLE or interval_us is None:
            return FAILED
        self.streams[link].set(name, interval_us, self._now_us())
        return ACCEPTED

    def _cmd_get_interval(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        name = ID_TO_NAME.get(finite_int(p[0]))
        if name not in STREAMABLE:
            return FAILED
        iv = self.streams[link].get(name)
        extra.append(M.MAVLink_message_interval_message(int(p[0]), iv if iv else -1))
        return ACCEPTED

    def _cmd_request_message(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        name = ID_TO_NAME.get(finite_int(p[0]))
        msg = None if name is None else self._message(name)
        if msg is None:  # unknown, or nothing to report now (no setpoint flown: ArduPilot too)
            return FAILED
        extra.append(msg)
        return ACCEPTED

    def _cmd_capabilities(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        extra.append(self._message("AUTOPILOT_VERSION"))
        return ACCEPTED

    def _cmd_home(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        extra.append(self._message("HOME_POSITION"))
        return ACCEPTED

    def _cmd_protocol_version(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        extra.append(self._message("PROTOCOL_VERSION"))
        return ACCEPTED

    def _cmd_condition_yaw(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        if not self.multicopter or not (self.armed and self.in_air):
            return self.p.refuse if self.multicopter else UNSUPPORTED
        if not all(math.isfinite(x) for x in p[:4]):
            return self.p.refuse
        self.condition_yaw(p[0], p[1], p[2], p[3])
        return ACCEPTED

    def _cmd_change_speed(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        speed = p[1]
        if not math.isfinite(speed):
            return self.p.refuse
        if speed > 0:
            self.speed_sp = speed
        elif speed != -1:  # -1 = no change
            return self.p.refuse
        return ACCEPTED

    def _cmd_reposition(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        """PX4 DO_REPOSITION (MAVSDK goto_location): hold at lat, lon (param5/6), alt AMSL."""
        if not (self.multicopter and self.armed and self.in_air):
            return self.p.refuse
        lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return self.p.refuse
        self._enter_mode(self.p.hold_mode)
        self.hold_xy = self.global_to_paper(lat, lon)
        if math.isfinite(alt):
            self.alt_sp = max(alt - self.origin[2], 0.0)
        if math.isfinite(p[0]) and p[0] > 0:
            self.speed_sp = p[0]
        return ACCEPTED

    def _cmd_mission_start(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        if not self.mission_startable():
            return self.p.refuse
        return self._set_mode(self.p.mission_mode)

    def _cmd_mission_current(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        seq = finite_int(p[0])
        return ACCEPTED if seq is not None and self.set_mission_current(seq) else DENIED


_COMMANDS: dict[int, Callable[..., int]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: Commands._cmd_arm,
    M.MAV_CMD_DO_SET_MODE: Commands._cmd_set_mode,
    M.MAV_CMD_NAV_TAKEOFF: Commands._cmd_takeoff,
    M.MAV_CMD_NAV_LAND: Commands._cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Commands._cmd_rtl,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: Commands._cmd_set_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: Commands._cmd_get_interval,
    M.MAV_CMD_REQUEST_MESSAGE: Commands._cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Commands._cmd_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: Commands._cmd_home,
    M.MAV_CMD_REQUEST_PROTOCOL_VERSION: Commands._cmd_protocol_version,
    M.MAV_CMD_CONDITION_YAW: Commands._cmd_condition_yaw,
    M.MAV_CMD_DO_CHANGE_SPEED: Commands._cmd_change_speed,
    M.MAV_CMD_DO_REPOSITION: Commands._cmd_reposition,
    M.MAV_CMD_MISSION_START: Commands._cmd_mission_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: Commands._cmd_mission_current,
    **MAINTENANCE_COMMANDS,
}

COMMAND_HANDLERS: dict[str, Handler] = {
    "COMMAND_LONG": Commands._on_command_long,
    "COMMAND_INT": Commands._on_command_int,
    "SET_MODE": Commands._on_set_mode,
}
