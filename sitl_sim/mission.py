"""The MAVLink mission microservice and AUTO-mode execution (a mixin of ``SimVehicle``).

Protocol (https://mavlink.io/en/services/mission.html), for each mission_type (0 mission,
1 fence, 2 rally): upload MISSION_COUNT -> MISSION_REQUEST_INT(0) (ArduPilot: MISSION_REQUEST)
-> MISSION_ITEM(_INT)(0) -> ... -> MISSION_ACK (the vehicle asks for each item in turn; a
repeated item is answered again, an item out of order or of another type ends the upload
with MISSION_ACK INVALID_SEQUENCE); MISSION_COUNT 0 clears with an ACK at once; ArduPilot's
MISSION_WRITE_PARTIAL_LIST replaces items start..end; download MISSION_REQUEST_LIST -> MISSION_COUNT, then MISSION_REQUEST(_INT)
-> MISSION_ITEM(_INT); MISSION_CLEAR_ALL -> MISSION_ACK; MISSION_SET_CURRENT and
DO_SET_MISSION_CURRENT -> MISSION_CURRENT. MISSION_CURRENT is streamed; MISSION_ITEM_REACHED is
sent (every link) when a mission item completes. Guided goto (MISSION_ITEM with current = 2)
goes to sitl_sim.guidance.

ArduPilot keeps home as mission item 0 (an uploaded item 0 is ignored and a download starts
with home); PX4 numbers the uploaded items from 0. The downloaded items carry what was uploaded.

AUTO (ArduCopter AUTO, PX4 AUTO.MISSION) flies NAV_TAKEOFF (climb to param7 above home; PX4:
at least MIS_TAKEOFF_ALT), NAV_WAYPOINT (fly to lat/lon/alt at the cruise speed; reached
within WPNAV_RADIUS / NAV_ACC_RAD, then param1 hold seconds), NAV_LAND (fly to the point if
given, descend, disarm), NAV_RETURN_TO_LAUNCH (home, then land) and DO_CHANGE_SPEED; other
commands are skipped (counted ``mission_skipped``). Landed and armed, the mission starts at
once (ArduCopter waits for throttle unless AUTO_OPTIONS says otherwise; a GCS here has none).
A mission that ends in the air holds position (ArduCopter: LOITER in AUTO; PX4: AUTO.LOITER).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from sitl_sim.mav import M, Message

if TYPE_CHECKING:
    from sitl_sim.handlers import Handler
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object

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


class Missions(_Vehicle):
    """Mission storage, the upload/download state machine and AUTO; expects SimVehicle."""

    def init_missions(self) -> None:
        self.missions: dict[int, list[Item]] = {MISSION: [], FENCE: [], RALLY: []}
        self._upload: dict | None = None  # {"type", "start", "end", "base", "items"}
        self.mission_seq = 0  # current item (wire numbering)
        self._mission_hold_until_us: int | None = None
        self._mission_state = "idle"  # idle | nav | landing | done
        self._home_item = self.p.mission_home_item  # see the module docstring
        self._reached: list[int] = []
        self._current_set = False  # MISSION_SET_CURRENT since the last upload
        self._current_sent = self._mission_current_fields()  # the last reported

    # ------------------------------------------------------------------ wire numbering
    def _wire_items(self, mtype: int) -> list[Item]:
        items = list(self.missions[mtype])
        if mtype == MISSION and self._home_item:
            lat, lon = self._local_to_global(*self._home_ned())
            home = Item(
                M.MAV_FRAME_GLOBAL, _NAV_WAYPOINT, 1, (0, 0, 0, 0), lat, lon, self.home_alt_m
            )
            items.insert(0, home)  # ArduPilot's item 0: home, altitude AMSL
        return items

    def _home_ned(self) -> tuple[float, float]:
        hx, hy = self.launch_xy
        return hy, hx

    # ------------------------------------------------------------------ handlers
    def _on_mission_count(self, m: Message, link: str) -> list[Message]:
        mtype = m.mission_type
        tgt = (m.get_srcSystem(), m.get_srcComponent())
        if mtype not in self.missions:
            return [self._ack(tgt, M.MAV_MISSION_UNSUPPORTED, mtype)]
        if m.count == 0:  # an empty upload: no requests, the ACK at once (both autopilots)
            self._upload = None
            self.missions[mtype] = []
            self._mission_changed(mtype)
            return [self._ack(tgt, M.MAV_MISSION_ACCEPTED, mtype)]
        self._upload = {"type": mtype, "start": 0, "end": m.count - 1, "base": [], "items": []}
        return [self._request(tgt, 0, mtype)]

    def _on_mission_write_partial_list(self, m: Message, link: str) -> list[Message]:
        """ArduPilot's partial upload: items start..end (wire numbering) replace the stored
        ones, or extend the list at its end (MissionItemProtocol.cpp
        handle_mission_write_partial_list); PX4 ignores the message."""
        mtype = m.mission_type
        tgt = (m.get_srcSystem(), m.get_srcComponent())
        if not self.p.mission_partial_upload:
            self.counters["rx_ignored"] += 1
            return []
        if mtype not in self.missions:
            return [self._ack(tgt, M.MAV_MISSION_UNSUPPORTED, mtype)]
        base = self._wire_items(mtype)
        start, end = m.start_index, m.end_index
        if not (0 <= start <= end <= len(base)):
            self.say_text(M.MAV_SEVERITY_WARNING, "Flight plan update rejected")
            return [self._ack(tgt, M.MAV_MISSION_ERROR, mtype)]
        self._upload = {"type": mtype, "start": start, "end": end, "base": base, "items": []}
        return [self._request(tgt, start, mtype)]

    def _request(self, tgt: tuple[int, int], seq: int, mtype: int) -> Message:
        """The request for upload item ``seq``: MISSION_REQUEST_INT (PX4), or the
        MISSION_REQUEST that ArduPilot's MissionItemProtocol::queued_request_send sends
        (answered with either item message; DroneKit answers only this one)."""
        if self.p.mission_request_int:
            return M.MAVLink_mission_request_int_message(*tgt, seq, mtype)
        return M.MAVLink_mission_request_message(*tgt, seq, mtype)

    def _on_mission_item(self, m: Message, link: str) -> list[Message]:
        if (m.current == 2 and m.get_type() == "MISSION_ITEM") or (
            m.current == 2 and self._upload is None
        ):
            return self._guided_goto_item(m)
        up = self._upload
        tgt = (m.get_srcSystem(), m.get_srcComponent())
        if up is None or m.mission_type != up["type"]:
            self.counters["mission_unexpected_item"] += 1
            return []
        want = up["start"] + len(up["items"])  # the seq requested last
        if m.seq == want - 1:  # our request crossed the client's resend: ask again for the next
            return [self._request(tgt, want, up["type"])]
        if m.seq != want:
            self._upload = None
            return [self._ack(tgt, M.MAV_MISSION_INVALID_SEQUENCE, m.mission_type)]
        up["items"].append(item_from(m))
        if want < up["end"]:
            return [self._request(tgt, want + 1, up["type"])]
        items = list(up["base"])
        for seq, item in enumerate(up["items"], up["start"]):
            if seq < len(items):
                items[seq] = item
            else:
                items.append(item)
        if up["type"] == MISSION and self._home_item:
            items = items[1:]  # ArduPilot: item 0 is home
        self.missions[up["type"]] = items
        self._upload = None
        self._mission_changed(up["type"])
        return [self._ack(tgt, M.MAV_MISSION_ACCEPTED, up["type"])]

    def _on_mission_request_list(self, m: Message, link: str) -> list[Message]:
        tgt = (m.get_srcSystem(), m.get_srcComponent())
        if m.mission_type not in self.missions:
            return [self._ack(tgt, M.MAV_MISSION_UNSUPPORTED, m.mission_type)]
        n = len(self._wire_items(m.mission_type))
        return [M.MAVLink_mission_count_message(*tgt, n, m.mission_type)]

    def _on_mission_request(self, m: Message, link: str) -> list[Message]:
        tgt = (m.get_srcSystem(), m.get_srcComponent())
        items = self._wire_items(m.mission_type) if m.mission_type in self.missions else []
        if not 0 <= m.seq < len(items):
            return [self._ack(tgt, M.MAV_MISSION_INVALID_SEQUENCE, m.mission_type)]
        as_int = m.get_type() == "MISSION_REQUEST_INT"
        current = int(m.mission_type == MISSION and m.seq == self.mission_seq)
        return [items[m.seq].message(m.seq, tgt, m.mission_type, as_int, current)]

    def _on_mission_clear_all(self, m: Message, link: str) -> list[Message]:
        tgt = (m.get_srcSystem(), m.get_srcComponent())
        if m.mission_type == M.MAV_MISSION_TYPE_ALL:
            for t in self.missions:
                self.missions[t] = []
                self._mission_changed(t)
        elif m.mission_type in self.missions:
            self.missions[m.mission_type] = []
            self._mission_changed(m.mission_type)
        else:
            return [self._ack(tgt, M.MAV_MISSION_UNSUPPORTED, m.mission_type)]
        return [self._ack(tgt, M.MAV_MISSION_ACCEPTED, m.mission_type)]

    def _on_mission_set_current(self, m: Message, link: str) -> list[Message]:
        self.set_mission_current(m.seq)
        return [self._msg_mission_current()]

    def _on_mission_ack(self, m: Message, link: str) -> list[Message]:
        return []  # the end of a download

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < max(len(self._wire_items(MISSION)), 1):
            return False
        self.mission_seq = seq
        self._current_set = True
        if self.behaviour == "mission":
            self.mission_begin(keep_seq=True)
        return True

    def _ack(self, tgt, result: int, mtype: int):
        return M.MAVLink_mission_ack_message(*tgt, result, mtype)

    def mission_restart(self) -> None:
        """After a reboot: the stored mission from its first item, not started."""
        self._mission_changed(MISSION)

    def _mission_changed(self, mtype: int) -> None:
        if mtype == MISSION:
            self._current_set = False
            self.mission_seq = 1 if self._home_item and self.missions[MISSION] else 0
            self._mission_state = "idle"

    def _guided_goto_item(self, m):
        """MISSION_ITEM(_INT) current = 2: ArduCopter's guided "fly to here"."""
        tgt = (m.get_srcSystem(), m.get_srcComponent())
        item = item_from(m)
        if self.behaviour != "guided" or not (self.armed and self.in_air):
            return [self._ack(tgt, M.MAV_MISSION_ERROR, m.mission_type)]
        x, y, alt = self.item_location(item)
        self.goto(x, y, alt)
        return [self._ack(tgt, M.MAV_MISSION_ACCEPTED, m.mission_type)]

    # ------------------------------------------------------------------ AUTO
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


MISSION_HANDLERS: dict[str, Handler] = {
    "MISSION_COUNT": Missions._on_mission_count,
    "MISSION_ITEM": Missions._on_mission_item,
    "MISSION_ITEM_INT": Missions._on_mission_item,
    "MISSION_REQUEST_LIST": Missions._on_mission_request_list,
    "MISSION_REQUEST": Missions._on_mission_request,
    "MISSION_REQUEST_INT": Missions._on_mission_request,
    "MISSION_CLEAR_ALL": Missions._on_mission_clear_all,
    "MISSION_SET_CURRENT": Missions._on_mission_set_current,
    "MISSION_ACK": Missions._on_mission_ack,
    "MISSION_WRITE_PARTIAL_LIST": Missions._on_mission_write_partial_list,
}
