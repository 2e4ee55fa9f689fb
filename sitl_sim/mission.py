"""The MAVLink mission microservice: storage, upload and download (a mixin of ``SimVehicle``).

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

AUTO-mode execution is ``sitl_sim.mission_auto`` (a base of ``Missions``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sitl_sim.mav import M, Message
from sitl_sim.mission_auto import MissionAuto
from sitl_sim.mission_items import _NAV_WAYPOINT, FENCE, MISSION, RALLY, Item, item_from

if TYPE_CHECKING:
    from sitl_sim.handlers import Handler


class Missions(MissionAuto):
    """Mission storage and the upload/download state machine (AUTO in its base);
    expects SimVehicle."""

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
