"""AUTO-mode execution of the stored mission (a mixin of ``SimVehicle``, under
``sitl_sim.mission.Missions``, which holds the protocol and the storage).

AUTO (ArduCopter AUTO, PX4 AUTO.MISSION) flies NAV_TAKEOFF (climb to param7 above home; PX4:
at least MIS_TAKEOFF_ALT), NAV_WAYPOINT (fly to lat/lon/alt at the cruise speed; reached
within WPNAV_RADIUS / NAV_ACC_RAD, then param1 hold seconds), NAV_LAND (fly to the point if
given, descend, disarm), NAV_RETURN_TO_LAUNCH (home, then land) and DO_CHANGE_SPEED; other
commands are skipped (counted ``mission_skipped``). Landed and armed, the mission starts at
once (ArduCopter waits for throttle unless AUTO_OPTIONS says otherwise; a GCS here has none).
A mission that ends in the air holds position (ArduCopter: LOITER in AUTO; PX4: AUTO.LOITER).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sitl_sim.mav import M
from sitl_sim.mission_items import (
    _AMSL_FRAMES,
    _DO_CHANGE_SPEED,
    _NAV_LAND,
    _NAV_RTL,
    _NAV_TAKEOFF,
    _NAV_WAYPOINT,
    MISSION,
    Item,
)

if TYPE_CHECKING:
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object


class MissionAuto(_Vehicle):
    """AUTO: the current item flown, reached, the next; MISSION_CURRENT's fields. The state
    is ``Missions.init_missions``'s."""

    missions: dict[int, list[Item]]
    mission_seq: int
    _mission_hold_until_us: int | None
    _mission_state: str
    _home_item: bool
    _reached: list[int]
    _current_set: bool
    _current_sent: tuple[int, int, int]

    def _wire_items(self, mtype: int) -> list[Item]:
        """The stored items of ``mtype`` as numbered on the wire (``Missions``)."""
        raise NotImplementedError

    def item_location(self, item: Item) -> tuple[float, float, float | None]:
        """Paper (x, y) and altitude above home of an item (lat/lon 0: the vehicle's own)."""
        if item.x == 0 and item.y == 0:
            x, y, _ = self.pose()
        else:
            x, y = self.global_to_paper(item.x / 1e7, item.y / 1e7)
        alt = item.z - self.origin[2] if item.frame in _AMSL_FRAMES else item.z
        return x, y, alt

    def mission_startable(self) -> bool:
        return bool(self.missions[MISSION])

    def _item(self) -> Item | None:
        items = self._wire_items(MISSION)
        if 0 <= self.mission_seq < len(items) and not (self._home_item and self.mission_seq == 0):
            return items[self.mission_seq]
        return None

    def mission_begin(self, keep_seq: bool = False) -> None:
        if self._item() is None or (not keep_seq and self._item() is None):
            self.mission_seq = 1 if self._home_item else 0
        self._mission_state = "start"
        self._mission_hold_until_us = None

    def mission_tick(self) -> None:
        """Start the current item if needed (called every tick before the motion), then
        report a changed MISSION_CURRENT at once, as both autopilots do besides its stream."""
        self._mission_step()
        fields = self._mission_current_fields()
        if fields != self._current_sent:  # a tuple compare per tick: the message only then
            self._current_sent = fields
            msg = M.MAVLink_mission_current_message(*fields, 0)
            for box in self.outbox.values():
                box.append(msg)

    def _mission_step(self) -> None:
        if self.behaviour != "mission" or not self.armed or self._mission_state != "start":
            return
        item = self._item()
        if item is None:
            self._mission_finished()
            return
        c = item.command
        if c == _DO_CHANGE_SPEED:
            if item.params[1] > 0:
                self.speed_sp = item.params[1]
            self._item_reached(nav=False)
            self._next_item()
        elif c == _NAV_TAKEOFF:
            floor = self.params[self.p.takeoff_alt_param] if self.p.takeoff_alt_param else 0.0
            alt = max(self.item_location(item)[2] or 0.0, floor, 0.5)
            self.alt_target_m = max(alt, self.alt_m)
            self.alt_sp = self.alt_target_m
            self.takeoff_active = True
            self._mission_state = "climb"
        elif c == _NAV_RTL and self.p.mission_rtl_hands_over and self.in_air:
            self._item_reached(nav=False)
            self._mission_finished()
            self._enter_mode(self.p.rtl_mode)
        elif c in (_NAV_WAYPOINT, _NAV_LAND, _NAV_RTL):
            if not self.in_air:  # a waypoint from the ground: climb first (PX4 does)
                floor = self.params[self.p.takeoff_alt_param] if self.p.takeoff_alt_param else 2.5
                self.alt_target_m = self.alt_sp = floor
                self.takeoff_active = True
                self._mission_state = "climb_then_nav"
                return
            self._mission_state = "nav"
            if c == _NAV_WAYPOINT:
                self.alt_sp = self.item_location(item)[2]
        else:
            self.counters["mission_skipped"] += 1
            self._item_reached(nav=False)
            self._next_item()

    def mission_target(self) -> tuple[float, float] | None:
        if self._mission_state != "nav":
            return None
        item = self._item()
        if item is None:
            return None
        if item.command == _NAV_RTL:
            return self.launch_xy
        if item.command == _NAV_LAND and item.x == 0 and item.y == 0:
            self._mission_state = "landing"
            return None
        x, y, _ = self.item_location(item)
        return x, y

    def mission_arrived(self) -> None:
        """The current nav item's horizontal target (or the takeoff climb) is reached."""
        item = self._item()
        if item is None:
            return
        if self._mission_state == "climb_then_nav":
            self._mission_state = "start"
            self.takeoff_active = False
            return
        if item.command in (_NAV_LAND, _NAV_RTL):
            self._mission_state = "landing"
            return
        if item.command == _NAV_WAYPOINT and self._mission_state == "nav":
            if abs(self.alt_m - (self.alt_sp or self.alt_m)) > 1.0:
                return  # still climbing or descending to the waypoint's altitude
            hold_us = round(max(item.params[0], 0.0) * 1e6)
            now = self._now_us()
            if self._mission_hold_until_us is None:
                self._mission_hold_until_us = now + hold_us
            if now < self._mission_hold_until_us:
                return
        self._item_reached()
        self._next_item()

    def item_accept_radius(self) -> float:
        item = self._item()
        if item is None or item.command != _NAV_WAYPOINT:
            return 0.0
        return max(item.params[1], 0.0)

    def mission_landing(self) -> bool:
        return self.behaviour == "mission" and self._mission_state == "landing"

    def mission_landed(self) -> None:
        if self._mission_state == "landing":
            self._item_reached()
            self._mission_state = "done"

    def _item_reached(self, nav: bool = True) -> None:
        """MISSION_ITEM_REACHED for the current item, on every link. Both autopilots report
        every completed item, DO commands included (PX4's MissionBlock counts a DO command
        reached at once; ArduCopter's ModeAuto::verify_command reports each), which is how
        MAVSDK sees a mission end (its last reached item before the RTL); the "Reached
        command" text is ArduCopter's for navigation items only."""
        seq = self.mission_seq
        self._reached.append(seq)
        msg = M.MAVLink_mission_item_reached_message(seq)
        for box in self.outbox.values():
            box.append(msg)
        if nav:
            self.say(M.MAV_SEVERITY_INFO, "reached", seq=seq)

    def _next_item(self) -> None:
        self.mission_seq += 1
        self._mission_hold_until_us = None
        self._mission_state = "start"

    def _mission_finished(self) -> None:
        self._mission_state = "done"
        self.say(M.MAV_SEVERITY_INFO, "mission_done", seq=self.mission_seq - 1)
        if self.in_air and self.p.mission_end_mode is not None:
            self._enter_mode(self.p.mission_end_mode)

    def _mission_current_fields(self) -> tuple[int, int, int]:
        """MISSION_CURRENT's (seq, total, mission_state). The total leaves ArduPilot's home
        out (GCS_MAVLINK::send_mission_current, as the message defines it); its seq is 0
        while no command is loaded (``get_current_nav_index``: a mission uploaded and neither
        started nor pointed at with MISSION_SET_CURRENT)."""
        total = len(self.missions[MISSION])
        state = {
            "idle": M.MISSION_STATE_NOT_STARTED if total else M.MISSION_STATE_NO_MISSION,
            "done": M.MISSION_STATE_COMPLETE,
        }.get(self._mission_state, M.MISSION_STATE_ACTIVE)
        unloaded = self._home_item and self._mission_state == "idle" and not self._current_set
        return (0 if unloaded else self.mission_seq), total, state

    def _msg_mission_current(self):
        return M.MAVLink_mission_current_message(*self._mission_current_fields(), 0)
