"""MAVLink message handlers of one simulated autopilot (a mixin of ``SimVehicle``).

Each ``_on_<message>`` takes one decoded, signature-checked message and returns the reply
messages (unpacked); ``HANDLERS`` maps message names to them. Commands (COMMAND_LONG /
COMMAND_INT, SET_MODE) are the mixin ``sitl_sim.commands``'s, the mission microservice's
messages ``sitl_sim.mission``'s; ``sitl_sim.autopilot`` joins the three tables.

Parameters: PARAM_VALUE carries each parameter's own MAV_PARAM_TYPE; integer parameters are
encoded as the personality does (ArduPilot: the value cast to float; PX4: the int32's bytes
in the float, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), and PARAM_SET is decoded alike.
MAVFTP (FILE_TRANSFER_PROTOCOL): a personality with ``mavftp`` (ArduPilot) serves the
read-only ``@PARAM/param.pck`` (``?withdefaults=1`` adds the defaults) through
``sitl_sim.mavftp``; the other answers every request at once with a NAK (FileNotFound for
opens, else UnknownCommand; sessions reset with an ACK), so a client such as MAVProxy falls
back to the parameter protocol without waiting for timeouts.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import TYPE_CHECKING

from sitl_sim.mav import M, Message
from sitl_sim.mavftp import param_pck
from sitl_sim.streams import ALL_DATA_STREAMS, DATA_STREAMS
from swarm_common.frames import (
    body_velocity_to_paper,
    ned_velocity_to_body,
    paper_to_ned,
    yaw_rate_to_w,
)
from swarm_common.wind import WIND_KINDS, Wind, WindSpec

if TYPE_CHECKING:
    from sitl_sim.autopilot import SimVehicle
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object

# a message handler: (vehicle, decoded message, link) -> the replies (unpacked)
Handler = Callable[["SimVehicle", Message, str], list[Message]]

_WIND_TYPES = {-1: None, **dict(enumerate(WIND_KINDS))}  # 0 none, 1 paper, ... 5 turbulence
_FRAMES_LOCAL = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED)
_REAL32 = M.MAV_PARAM_TYPE_REAL32
# MAVFTP (mavlink.io/en/services/ftp.html): opcodes and NAK error codes
_FTP_TERMINATE, _FTP_RESET, _FTP_LIST, _FTP_OPEN_RO = 1, 2, 3, 4
_FTP_OPEN_WO, _FTP_CREATE, _FTP_ACK, _FTP_NAK = 11, 6, 128, 129
_FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 7, 10
PARAM_PCK = "@PARAM/param.pck"  # ArduPilot's parameter file (AP_Filesystem_Param)


class Handlers(_Vehicle):
    """Message handlers; expects the state attributes of ``sitl_sim.autopilot.SimVehicle``."""

    def _on_heartbeat(self, m: Message, link: str) -> list[Message]:
        return []

    def _lockstep_stale(self, m: Message) -> bool:
        """Tick n is answered: a setpoint of another tick arriving now (a late duplicate, a
        replay, a flood) must not override the answer the plant will integrate."""
        sim = self.sim
        return (
            self.lockstep
            and self.answered_tick == sim.tick
            and m.time_boot_ms != sim.stamp_ms - self.boot_ms
        )

    def _after_setpoint(self, m: Message, taken: bool) -> None:
        """Book-keeping common to both frames: timeouts, the lock-step answer."""
        now = self._now_us()
        self.last_sp_us = now
        self.sp_times.append(now)
        stamped = self.lockstep and m.time_boot_ms == self.sim.stamp_ms - self.boot_ms
        if stamped:  # answers this tick even if a mode change makes it active only now
            self.answered_tick = self.sim.tick
        if taken:
            self.dropped = False
            if stamped:
                self.misses = 0
            elif self.lockstep:
                self.counters["sp_stale_stamp"] += 1

    def _on_setpoint(self, m: Message, link: str) -> list[Message]:
        if self._lockstep_stale(m):
            self.counters["sp_late_stale"] += 1
            return []
        if self.multicopter:
            taken = self.setpoint_local(m)
            if taken is not None:
                self._after_setpoint(m, taken)
            return []
        c = self.counters
        frame = m.coordinate_frame
        if frame not in self.p.velocity_frames:
            c["sp_bad_frame"] += 1
            return []
        mask = m.type_mask
        if (mask & 0o7) != 0o7 or (mask & 0o70) or (mask & 0o700) != 0o700 or not mask & 1024:
            c["sp_unsupported_mask"] += 1
            return []
        yaw_rate = 0.0 if mask & 2048 else m.yaw_rate
        vals = (m.vx, m.vy, m.vz, yaw_rate)
        if not all(math.isfinite(x) for x in vals):
            c["sp_nonfinite"] += 1
            return []
        theta = float(self.sim.state.pose[self.index, 2])
        if frame in _FRAMES_LOCAL:
            yaw = paper_to_ned(0.0, 0.0, theta)[2]
            v = ned_velocity_to_body(m.vx, m.vy, yaw)[0]
        else:
            v = body_velocity_to_paper(m.vx, m.vy)
        w = yaw_rate_to_w(yaw_rate)
        self.sp = (v, w, -m.vz)
        if not self.setpoints_apply():
            c["sp_not_applied"] += 1
            self._after_setpoint(m, False)
            return []
        self.cmd = (v, w)
        self.cmd_climb = -m.vz
        c["sp_accepted"] += 1
        self._after_setpoint(m, True)
        return []

    def _on_setpoint_global(self, m: Message, link: str) -> list[Message]:
        if self._lockstep_stale(m):
            self.counters["sp_late_stale"] += 1
            return []
        if not self.multicopter:
            self.counters["sp_bad_frame"] += 1  # the unicycle flies body velocity only
            return []
        taken = self.setpoint_global(m)
        if taken is not None:
            self._after_setpoint(m, taken)
        return []

    def _on_param_request_list(self, m: Message, link: str) -> list[Message]:
        return [self._param_value(n) for n in self.param_names]

    def _on_param_request_read(self, m: Message, link: str) -> list[Message]:
        name = m.param_id
        if m.param_index >= 0:
            if m.param_index >= len(self.param_names):
                self.counters["param_unknown"] += 1
                return []
            name = self.param_names[m.param_index]
        if name not in self.params:
            self.counters["param_unknown"] += 1
            return []
        return [self._param_value(name)]

    def _on_param_set(self, m: Message, link: str) -> list[Message]:
        name = m.param_id
        if name not in self.params:
            self.counters["param_unknown"] += 1
            return []
        value = self._decode_param(name, m.param_value)
        if value is None:  # NaN / inf: ignored, no answer (as before the parameter existed)
            self.counters["param_unknown"] += 1
            return []
        if name == "SIM_WIND_TYPE" and int(value) not in _WIND_TYPES:
            self.counters["param_rejected"] += 1
            return [self._param_value(name)]
        old = self.params[name]
        self.params[name] = value
        if name == "SIM_LOCKSTEP":
            self.lockstep = value >= 0.5
            self.params[name] = 1.0 if self.lockstep else 0.0
        if name.startswith("SIM_WIND_"):
            try:
                self._rebuild_wind()
            except (ValueError, OverflowError):  # e.g. a negative SIM_WIND_SEED: keep the old
                self.params[name] = old
                self._rebuild_wind()
                self.counters["param_rejected"] += 1
        if name in self.plant_params:
            self.refresh_limits()
        return [self._param_value(name)]

    def _decode_param(self, name: str, wire: float) -> float | None:
        """A PARAM_SET value in this personality's encoding -> the value (None: not valid)."""
        ptype = self.param_types[name]
        if ptype == _REAL32:
            return float(wire) if math.isfinite(wire) else None
        if self.p.param_bytewise:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(round(wire)) if math.isfinite(wire) else None

    def encode_param(self, name: str) -> float:
        """The float PARAM_VALUE carries for parameter ``name`` (see the module docstring)."""
        value = self.params[name]
        if self.param_types[name] != _REAL32 and self.p.param_bytewise:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return value

    def _on_timesync(self, m: Message, link: str) -> list[Message]:
        if m.tc1 != 0:
            return []
        return [M.MAVLink_timesync_message(self._now_us() * 1000, m.ts1)]

    def _on_ping(self, m: Message, link: str) -> list[Message]:
        if m.target_system != 0:
            return []
        return [M.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent())]

    def _on_request_data_stream(self, m: Message, link: str) -> list[Message]:
        if not self.p.data_streams:  # PX4 does not implement REQUEST_DATA_STREAM
            self.counters["rx_ignored"] += 1
            return []
        names = ALL_DATA_STREAMS if m.req_stream_id == 0 else DATA_STREAMS.get(m.req_stream_id)
        if not names:
            self.counters["stream_unknown"] += 1
            return []
        rate = m.req_message_rate if m.start_stop else 0
        for n in names:
            self.streams[link].set(n, round(1e6 / rate) if rate > 0 else -1, self._now_us())
        return []

    def _on_file_transfer_protocol(self, m: Message, link: str) -> list[Message]:
        """MAVFTP: served, or an immediate NAK (ACK for session resets): the module docstring."""
        payload = bytes(m.payload)
        if len(payload) < 12:
            self.counters["ftp_malformed"] += 1
            return []
        if self.p.mavftp:
            out = self.ftp.handle(payload) or []
            self.counters["ftp_replies"] += len(out)
            tgt = (m.get_srcSystem(), m.get_srcComponent())
            return [
                M.MAVLink_file_transfer_protocol_message(0, *tgt, list(p.ljust(251, b"\0")))
                for p in out
            ]
        seq = payload[0] | payload[1] << 8
        session, opcode = payload[2], payload[3]
        if opcode in (_FTP_TERMINATE, _FTP_RESET):
            reply, data = _FTP_ACK, b""
        elif opcode in (_FTP_OPEN_RO, _FTP_LIST, _FTP_OPEN_WO, _FTP_CREATE):
            reply, data = _FTP_NAK, bytes([_FTP_ERR_FILE_NOT_FOUND])
        else:
            reply, data = _FTP_NAK, bytes([_FTP_ERR_UNKNOWN_COMMAND])
        rseq = (seq + 1) & 0xFFFF
        header = struct.pack("<HBBBBBBI", rseq, session, reply, len(data), opcode, 0, 0, 0)
        body = (header + data).ljust(251, b"\0")
        self.counters["ftp_nak" if reply == _FTP_NAK else "ftp_ack"] += 1
        return [
            M.MAVLink_file_transfer_protocol_message(
                0, m.get_srcSystem(), m.get_srcComponent(), list(body)
            )
        ]

    def _ftp_file(self, path: str) -> bytes | None:
        """The virtual file at ``path``: this vehicle's parameters as ArduPilot packs them."""
        base, _, query = path.partition("?")
        if base != PARAM_PCK:
            return None
        defaults = "withdefaults=1" in query.split("&")
        return param_pck(
            (n, self.params[n], self.param_types[n], self.p.params[n][0] if defaults else None)
            for n in self.param_names
        )

    def _on_setup_signing(self, m: Message, link: str) -> list[Message]:
        """SETUP_SIGNING on this vehicle's own link: accepted when the link does not sign yet
        or the message itself was signed with the current key; an all-zero key turns signing
        off. The shared GCS link keeps its configured key (refused, counted)."""
        ch = self.channels[link]
        if link != "api" or (ch.signing and not m.get_signed()):
            self.counters["setup_signing_refused"] += 1
            return []
        key = bytes(m.secret_key)
        ch.configure_signing(None if not any(key) else key, m.initial_timestamp)
        self.counters["setup_signing"] += 1
        return []

    # ------------------------------------------------------------------ wind
    def _rebuild_wind(self) -> None:
        kind = _WIND_TYPES.get(int(self.params["SIM_WIND_TYPE"]))
        if kind is None:
            spec = self.vcfg.wind
        else:
            g = self.params
            spec = WindSpec(
                kind=kind,
                mean=(g["SIM_WIND_D1"], g["SIM_WIND_D2"]),
                amplitude=(g["SIM_WIND_A1"], g["SIM_WIND_A2"]),
                frequency_hz=(g["SIM_WIND_F1"], g["SIM_WIND_F2"]),
                sigma=(g["SIM_WIND_T1"], g["SIM_WIND_T2"]),
                length_m=g["SIM_WIND_TLEN"] if g["SIM_WIND_TLEN"] > 0 else 50.0,
                seed=int(g["SIM_WIND_SEED"]),
            )
        self.wind = vehicle_wind(spec, self.index, self.cfg.dt_s)


def vehicle_wind(spec: WindSpec, index: int, dt_s: float) -> Wind:
    """Vehicle ``index``'s own wind: its turbulence stream is ``default_rng([seed, index])``,
    the same row a batched reference simulation draws for that vehicle (Wind.build ids)."""
    return Wind.build(spec, 1, dt_s, ids=(index,))


HANDLERS: dict[str, Handler] = {
    "HEARTBEAT": Handlers._on_heartbeat,
    "SET_POSITION_TARGET_LOCAL_NED": Handlers._on_setpoint,
    "SET_POSITION_TARGET_GLOBAL_INT": Handlers._on_setpoint_global,
    "PARAM_REQUEST_LIST": Handlers._on_param_request_list,
    "PARAM_REQUEST_READ": Handlers._on_param_request_read,
    "PARAM_SET": Handlers._on_param_set,
    "TIMESYNC": Handlers._on_timesync,
    "PING": Handlers._on_ping,
    "REQUEST_DATA_STREAM": Handlers._on_request_data_stream,
    "FILE_TRANSFER_PROTOCOL": Handlers._on_file_transfer_protocol,
    "SETUP_SIGNING": Handlers._on_setup_signing,
}
