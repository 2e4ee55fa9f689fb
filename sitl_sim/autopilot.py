"""One simulated autopilot: socket-free MAVLink handling, modes, failsafes and telemetry.

``SimVehicle.handle(data, link) -> list[bytes]`` takes one datagram and returns the reply
frames for the same link; ``SimVehicle.telemetry(link) -> list[bytes]`` returns the streamed
messages due at the simulator's current tick (streams run on simulated time). The plant state
itself lives in the simulator (``SitlCore``), batched over vehicles, and is integrated by
``swarm_common.vehicle.step``; this class decides the command and disturbance each tick and keeps
the autopilot's state (mode, arming, altitude, timeouts).

Velocity setpoints (SET_POSITION_TARGET_LOCAL_NED). Accepted type_masks: position and
acceleration ignored, yaw angle ignored, velocity used; yaw rate used unless its ignore bit
(2048) is set (then w = 0). So 1479 (0x05C7, velocity + yaw rate) and 3527 (velocity only).
Frames: LOCAL_NED (1) and BODY_NED (8) on both personalities, plus LOCAL_OFFSET_NED (7) and
BODY_OFFSET_NED (9) on ArduPilot. The unicycle's command is v = vx for body frames and, for
local frames, the forward component of (vn, ve) at the vehicle's current heading (the
lateral part is dropped: a unicycle cannot move sideways); w = −yaw_rate; vz drives the
altitude. Position, acceleration or yaw-angle targets, other frames and non-finite values are
dropped and counted (this SITL models velocity control only). In lock-step, once the current
tick is answered by a setpoint stamped for it, setpoints with any other stamp are dropped
until the tick advances (``sp_late_stale``): a replayed or duplicated old frame cannot override
the answer. Command parameters that are NaN or ±inf never raise: they are refused with the
personality's result (ArduPilot and PX4 compare floats, so a non-finite value simply matches
nothing).

Parameters (PARAM_SET / PARAM_REQUEST_*; all REAL32). Wind at run time, in the paper's
input-channel model (d1 m/s along the heading, d2 rad/s on the yaw rate):
SIM_WIND_TYPE (-1 = the scenario's wind, 0 none, 1 paper, 2 paper_alt, 3 constant, 4 gust,
5 turbulence), SIM_WIND_D1 / SIM_WIND_D2 (mean d1, d2), SIM_WIND_A1 / _A2 (gust amplitude),
SIM_WIND_F1 / _F2 (gust frequency, Hz), SIM_WIND_T1 / _T2 (turbulence sigma), SIM_WIND_TLEN
(turbulence scale length, m), SIM_WIND_SEED (turbulence seed; vehicle i draws the stream
(seed, i)). Any SIM_WIND_* change rebuilds the vehicle's wind from these values (the wind
index k keeps counting). ArduPilot also has GUID_TIMEOUT, WPNAV_SPEED_UP, LAND_SPEED, WPNAV_SPEED,
RTL_SPEED; PX4 MIS_TAKEOFF_ALT, MPC_TKO_SPEED, MPC_LAND_SPEED, MPC_XY_CRUISE, COM_OF_LOSS_T.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from typing import TYPE_CHECKING

from sitl_sim.config import SitlConfig, VehicleConfig
from sitl_sim.mav import Channel, M
from sitl_sim.personality import (
    ACCEPTED,
    DENIED,
    FAILED,
    FORCE_MAGIC,
    PERSONALITY,
    UNSUPPORTED,
)
from swarm_common.frames import (
    body_velocity_to_paper,
    ned_velocity_to_body,
    paper_to_ned,
    yaw_rate_to_w,
)
from swarm_common.wind import WIND_KINDS, Wind, WindSpec

if TYPE_CHECKING:
    from sitl_sim.core import SitlCore

EARTH_RADIUS_M = 6378137.0
STREAMABLE = (
    "HEARTBEAT",
    "SYS_STATUS",
    "SYSTEM_TIME",
    "ATTITUDE",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "EXTENDED_SYS_STATE",
    "HOME_POSITION",
)
_ID_TO_NAME = {getattr(M, f"MAVLINK_MSG_ID_{n}"): n for n in (*STREAMABLE, "AUTOPILOT_VERSION")}
_WIND_TYPES = {-1: None, **dict(enumerate(WIND_KINDS))}  # 0 none, 1 paper, ... 5 turbulence
_FRAMES_LOCAL = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED)
# REQUEST_DATA_STREAM groups (ArduPilot) -> our streams
_DATA_STREAMS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS",),
    M.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    M.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "EXTENDED_SYS_STATE"),
}

FROZEN, PLANT, HOLD, RTL = 0, 1, 2, 3  # what the plane position does this tick


class Streams:
    """Per-link message intervals on simulated time (integer microseconds).

    Every stream is due on the grid of its interval (t = 0, iv, 2 iv, ...), whenever it was
    requested: two streams at the same rate carry the same time_boot_ms, so a client can pair
    LOCAL_POSITION_NED and ATTITUDE of one instant whatever the order its requests arrived in."""

    def __init__(self, hz: dict[str, float]) -> None:
        self.default = {n: round(1e6 / r) for n, r in hz.items()}
        self.interval = dict(self.default)
        self.next_due = dict.fromkeys(self.interval, 0)
        self.next_any = 0  # earliest next_due of any enabled stream

    def set(self, name: str, interval_us: int, now_us: int) -> None:
        """MAVLink semantics: -1 disable, 0 default rate, > 0 interval in µs."""
        if interval_us == 0:
            iv = self.default.get(name, 0)
        elif interval_us < 0:
            iv = 0
        else:
            iv = interval_us
        self.interval[name] = iv
        due = now_us if iv <= 0 else -(-now_us // iv) * iv  # the next grid point, now included
        self.next_due[name] = due
        self.next_any = min(self.next_any, due)

    def get(self, name: str) -> int:
        return self.interval.get(name, 0)

    def due(self, now_us: int) -> list[str]:
        if now_us < self.next_any:
            return []
        out = []
        nxt_any = None
        next_due = self.next_due
        for name, iv in self.interval.items():
            if iv <= 0:
                continue
            if now_us >= next_due[name]:
                out.append(name)
                nxt = next_due[name] + iv
                next_due[name] = nxt if nxt > now_us else (now_us // iv + 1) * iv
            if nxt_any is None or next_due[name] < nxt_any:
                nxt_any = next_due[name]
        self.next_any = nxt_any if nxt_any is not None else 1 << 62
        return out


class SimVehicle:
    """Vehicle ``index`` (sysid index + 1, compid 1) of a SitlCore."""

    def __init__(self, index: int, vcfg: VehicleConfig, cfg: SitlConfig, sim: SitlCore) -> None:
        self.index = index
        self.sysid = index + 1
        self.compid = 1
        self.cfg = cfg
        self.vcfg = vcfg
        self.sim = sim
        self.p = PERSONALITY[vcfg.personality]
        self.is_px4 = self.p.name == "px4"
        # signing: the API link uses this vehicle's own key (else the fleet key); the shared
        # GCS link always the fleet key (its datagrams are parsed before the target is known)
        allow = cfg.signing_allow_unsigned
        api_key = vcfg.api_signing_key(cfg.signing_key)
        self.channels = {
            "api": Channel(self.sysid, self.compid, api_key, allow, link_id=0),
            "gcs": Channel(self.sysid, self.compid, cfg.signing_key, allow, link_id=1),
        }
        self.streams = {
            "api": Streams(self.p.stream_hz_api),
            "gcs": Streams(self.p.stream_hz_gcs),
        }
        self.params: dict[str, float] = dict(self.p.params)
        self.params["MAV_SYS_ID" if self.is_px4 else "SYSID_THISMAV"] = float(self.sysid)
        self.param_names = list(self.params)
        self.wind = vehicle_wind(vcfg.wind, index, cfg.dt_s)
        self.counters: Counter = Counter()
        self._rx_dropped: Counter = Counter()
        self.tlog = None  # set by the simulator: object with write(raw: bytes)
        # autopilot state
        self.mode = self.p.boot_mode
        self.armed = False
        self.alt_m = 0.0
        self.alt_target_m = 0.0
        self.climb_m_s = 0.0
        self.in_air = False
        self.takeoff_active = False
        self.vel_ctrl = False  # ArduCopter GUIDED velocity sub-mode active
        self.rtl_landing = False
        self.cmd = (0.0, 0.0)  # (v m/s, w rad/s) being flown
        self.cmd_climb = 0.0  # m/s up
        self.sp = None  # latest decoded setpoint (v, w, climb)
        self.last_sp_us: int | None = None
        self.sp_times: deque[int] = deque(maxlen=8)
        self.answered_tick = -1
        self.misses = 0
        self.dropped = False
        self.epoch_tick: int | None = None
        self.last_k = -1
        self.launch_xy = (float(vcfg.pose[0]), float(vcfg.pose[1]))
        self._ned_tick = -1
        self._ned_cached = (0.0, 0.0, 0.0)
        self._ned_vel_cached = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ state queries
    @property
    def behaviour(self) -> str:
        return self.p.behaviour[self.mode]

    @property
    def velocity_controlled(self) -> bool:
        """Armed, airborne and flown by velocity setpoints (GUIDED velocity / OFFBOARD)."""
        if not (self.armed and self.in_air):
            return False
        b = self.behaviour
        return b == "offboard" or (b == "guided" and self.vel_ctrl)

    @property
    def gated(self) -> bool:
        """The lock-step clock waits for this vehicle's setpoint."""
        return self.velocity_controlled and not self.dropped

    def _now_us(self) -> int:
        return self.sim.t_us

    # ------------------------------------------------------------------ input
    def handle(self, data: bytes, link: str = "api") -> list[bytes]:
        """One datagram in, reply frames (same link) out. Never raises on bad input."""
        res = self.channels[link].parse(data, self._rx_dropped)
        if res.dropped:
            for reason, n in res.dropped.items():
                self.counters[f"rx_{reason}"] += n
            res.dropped.clear()
        out: list[bytes] = []
        for m in res.messages:
            out.extend(self.handle_message(m, link))
        return out

    def handle_message(self, m, link: str = "api") -> list[bytes]:
        """One decoded message (already signature-checked) -> reply frames."""
        if self.tlog is not None:
            self.tlog.write(bytes(m.get_msgbuf()))
        self.counters["rx_messages"] += 1
        tgt = getattr(m, "target_system", None)
        if tgt is not None and tgt not in (0, self.sysid):
            self.counters["rx_wrong_target"] += 1
            return []
        tcomp = getattr(m, "target_component", None)
        if tcomp is not None and tcomp not in (0, self.compid):
            self.counters["rx_wrong_target"] += 1
            return []
        handler = _HANDLERS.get(m.get_type())
        if handler is None:
            self.counters["rx_ignored"] += 1
            return []
        try:
            replies = handler(self, m, link)
        except Exception:  # a message we cannot interpret must not take the simulator down
            self.counters["rx_handler_error"] += 1
            return []
        return [self._pack(link, r) for r in replies]

    def _pack(self, link: str, msg) -> bytes:
        buf = self.channels[link].pack(msg)
        if self.tlog is not None:
            self.tlog.write(buf)
        return buf

    # ------------------------------------------------------------------ handlers
    def _on_heartbeat(self, m, link):
        return []

    def _on_command_long(self, m, link):
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        return self._command(m, m.command, params, link)

    def _on_command_int(self, m, link):
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        return self._command(m, m.command, params, link)

    def _command(self, m, command: int, p: tuple, link: str):
        self.counters["commands"] += 1
        extra: list = []
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(p[0], p[1])
        elif command == M.MAV_CMD_DO_SET_MODE:
            result = self._do_set_mode(p[0], p[1], p[2])
        elif command == M.MAV_CMD_NAV_TAKEOFF:
            result = self._takeoff(p[6])
        elif command == M.MAV_CMD_NAV_LAND:
            result = self._set_mode(self.p.land_mode)
        elif command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._set_mode(self.p.rtl_mode)
        elif command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, p[0], p[1])
        elif command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = _ID_TO_NAME.get(_finite_int(p[0]))
            if name in STREAMABLE:
                iv = self.streams[link].get(name)
                extra.append(M.MAVLink_message_interval_message(int(p[0]), iv if iv else -1))
                result = ACCEPTED
            else:
                result = FAILED
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            name = _ID_TO_NAME.get(_finite_int(p[0]))
            if name is None:
                result = FAILED
            else:
                extra.append(self._message(name))
                result = ACCEPTED
        elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra.append(self._message("AUTOPILOT_VERSION"))
            result = ACCEPTED
        elif command == M.MAV_CMD_GET_HOME_POSITION:
            extra.append(self._message("HOME_POSITION"))
            result = ACCEPTED
        else:
            result = UNSUPPORTED
        if result != ACCEPTED:
            self.counters["commands_refused"] += 1
        ack = M.MAVLink_command_ack_message(
            command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
        )
        return [ack, *extra]

    def _on_set_mode(self, m, link):
        if not m.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = DENIED
        else:
            result = self._set_mode(self.p.mode_from_custom(m.custom_mode))
        if result != ACCEPTED:
            self.counters["commands_refused"] += 1
        command = M.MAV_CMD_DO_SET_MODE if self.is_px4 else M.MAVLINK_MSG_ID_SET_MODE
        return [
            M.MAVLink_command_ack_message(
                command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        ]

    def _on_setpoint(self, m, link):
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
        sim = self.sim
        if sim.lockstep and self.answered_tick == sim.tick and m.time_boot_ms != sim.stamp_ms:
            # Tick n is answered: a setpoint of another tick arriving now (a late duplicate, a
            # replay, a flood) must not override the answer the plant will integrate.
            c["sp_late_stale"] += 1
            return []
        theta = float(self.sim.state.pose[self.index, 2])
        if frame in _FRAMES_LOCAL:
            yaw = paper_to_ned(0.0, 0.0, theta)[2]
            v = ned_velocity_to_body(m.vx, m.vy, yaw)[0]
        else:
            v = body_velocity_to_paper(m.vx, m.vy)
        w = yaw_rate_to_w(yaw_rate)
        now = self._now_us()
        self.sp = (v, w, -m.vz)
        self.last_sp_us = now
        stamped = self.sim.lockstep and m.time_boot_ms == self.sim.stamp_ms
        if stamped:  # answers this tick even if a mode change makes it active only now
            self.answered_tick = self.sim.tick
        if self.is_px4:
            self.sp_times.append(now)
            apply = self.mode == "OFFBOARD"
        else:
            apply = self.mode == "GUIDED" and self.armed and (self.in_air or self.takeoff_active)
        if not apply:
            c["sp_not_applied"] += 1
            return []
        if not self.is_px4:
            self.vel_ctrl = True
            self.takeoff_active = False  # a velocity setpoint ends the takeoff (ArduCopter)
        self.cmd = (v, w)
        self.cmd_climb = -m.vz
        c["sp_accepted"] += 1
        self.dropped = False
        if stamped:
            self.misses = 0
        elif self.sim.lockstep:
            c["sp_stale_stamp"] += 1
        return []

    def _on_param_request_list(self, m, link):
        return [self._param_value(n) for n in self.param_names]

    def _on_param_request_read(self, m, link):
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

    def _on_param_set(self, m, link):
        name = m.param_id
        if name not in self.params or not math.isfinite(m.param_value):
            self.counters["param_unknown"] += 1
            return []
        if name == "SIM_WIND_TYPE" and int(m.param_value) not in _WIND_TYPES:
            self.counters["param_rejected"] += 1
            return [self._param_value(name)]
        old = self.params[name]
        self.params[name] = float(m.param_value)
        if name.startswith("SIM_WIND_"):
            try:
                self._rebuild_wind()
            except (ValueError, OverflowError):  # e.g. a negative SIM_WIND_SEED: keep the old
                self.params[name] = old
                self._rebuild_wind()
                self.counters["param_rejected"] += 1
        return [self._param_value(name)]

    def _on_timesync(self, m, link):
        if m.tc1 != 0:
            return []
        return [M.MAVLink_timesync_message(self._now_us() * 1000, m.ts1)]

    def _on_ping(self, m, link):
        if m.target_system != 0:
            return []
        return [M.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent())]

    def _on_request_data_stream(self, m, link):
        if self.is_px4:  # PX4 does not implement REQUEST_DATA_STREAM
            self.counters["rx_ignored"] += 1
            return []
        names = STREAMABLE[1:] if m.req_stream_id == 0 else _DATA_STREAMS.get(m.req_stream_id)
        if not names:
            self.counters["stream_unknown"] += 1
            return []
        rate = m.req_message_rate if m.start_stop else 0
        for n in names:
            self.streams[link].set(n, round(1e6 / rate) if rate > 0 else -1, self._now_us())
        return []

    # ------------------------------------------------------------------ command logic
    def _arm_disarm(self, p1: float, p2: float) -> int:
        force = _finite_int(p2) == FORCE_MAGIC
        if p1 == 1.0:
            if self.armed:
                return ACCEPTED
            if not force and self.mode not in self.p.arm_modes:
                return self.p.refuse
            if not force and self.mode == "OFFBOARD" and not self._offboard_stream_ok():
                return self.p.refuse
            self.armed = True
            return ACCEPTED
        if p1 == 0.0:
            if not self.armed:
                return ACCEPTED
            if self.in_air and not force:
                return self.p.refuse
            self._disarm()
            return ACCEPTED
        return DENIED if self.is_px4 else UNSUPPORTED

    def _disarm(self) -> None:
        self.armed = False
        self.in_air = False
        self.alt_m = 0.0
        self.takeoff_active = False
        self.vel_ctrl = False
        self.rtl_landing = False
        self.cmd = (0.0, 0.0)
        self.cmd_climb = 0.0

    def _do_set_mode(self, p1: float, p2: float, p3: float) -> int:
        base = _finite_int(p1)
        if base is None or not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        return self._set_mode(self.p.mode_from_command(p2, p3))

    def _set_mode(self, mode: str | None) -> int:
        if mode is None:
            return self.p.refuse
        if mode == "OFFBOARD" and not self._offboard_stream_ok():
            return self.p.refuse
        self._enter_mode(mode)
        return ACCEPTED

    def _enter_mode(self, mode: str) -> None:
        if mode == self.mode:
            return
        self.mode = mode
        self.vel_ctrl = False
        self.rtl_landing = False
        self.takeoff_active = False
        self.cmd = (0.0, 0.0)
        self.cmd_climb = 0.0
        b = self.behaviour
        if b == "takeoff":
            self.alt_target_m = max(self.params["MIS_TAKEOFF_ALT"], self.alt_m)
            self.takeoff_active = True
        elif b == "offboard" and self.sp is not None:
            v, w, climb = self.sp
            self.cmd = (v, w)
            self.cmd_climb = climb

    def _offboard_stream_ok(self) -> bool:
        """PX4: setpoints are streaming at > 2 Hz: the last two arrived < 0.5 s apart and the
        newest is < 0.5 s old (simulated time). Real PX4 checks only the newest's age against
        COM_OF_LOSS_T; the stricter rule follows PX4's documented requirement."""
        if len(self.sp_times) < 2:
            return False
        now = self._now_us()
        return now - self.sp_times[-1] < 500_000 and self.sp_times[-1] - self.sp_times[-2] < 500_000

    def _takeoff(self, p7: float) -> int:
        if self.is_px4:
            if p7 == p7 and math.isfinite(p7):
                alt = p7 - self.cfg.home_alt_m  # PX4: param7 is AMSL
            else:
                alt = self.params["MIS_TAKEOFF_ALT"]
            if self.mode in (self.p.land_mode, self.p.rtl_mode) and self.in_air:
                return self.p.refuse
            self._enter_mode("AUTO.TAKEOFF")
            self.alt_target_m = max(alt, self.alt_m, 0.5)
            self.takeoff_active = True
            return ACCEPTED
        if not (self.armed and self.mode in self.p.takeoff_modes and not self.in_air):
            return FAILED
        if not (p7 == p7 and p7 > 0):
            return FAILED
        self.alt_target_m = float(p7)
        self.takeoff_active = True
        return ACCEPTED

    def _set_interval(self, link: str, p1: float, p2: float) -> int:
        name = _ID_TO_NAME.get(_finite_int(p1))
        interval_us = _finite_int(p2)
        if name not in STREAMABLE or interval_us is None:
            return FAILED
        self.streams[link].set(name, interval_us, self._now_us())
        return ACCEPTED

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

    # ------------------------------------------------------------------ per tick
    def plan(self, tick: int) -> tuple[int, float, float, float, float]:
        """Failsafes, then (kind, v, w, d1, d2) for integrating tick ``tick``."""
        self._failsafes()
        if not (self.armed and self.in_air):
            return FROZEN, 0.0, 0.0, 0.0, 0.0
        if self.velocity_controlled:
            if self.epoch_tick is None:
                self.epoch_tick = tick
            k = tick - self.epoch_tick if self.cfg.wind_epoch == "first_setpoint" else tick
            self.last_k = k
            d = self.wind.at(k)[0]
            return PLANT, self.cmd[0], self.cmd[1], float(d[0]), float(d[1])
        if self.behaviour == "rtl" and not self.rtl_landing:
            return RTL, 0.0, 0.0, 0.0, 0.0
        return HOLD, 0.0, 0.0, 0.0, 0.0

    def _failsafes(self) -> None:
        now = self._now_us()
        if self.is_px4:
            if self.mode == "OFFBOARD":
                lost = self.params["COM_OF_LOSS_T"] * 1e6
                if self.last_sp_us is None or now - self.last_sp_us > lost:
                    self.counters["offboard_loss"] += 1
                    self._enter_mode(self.p.hold_mode)
        elif self.vel_ctrl and self.mode == "GUIDED":
            timeout = self.params["GUID_TIMEOUT"] * 1e6
            if self.last_sp_us is None or now - self.last_sp_us > timeout:
                self.counters["guided_timeout"] += 1
                self.vel_ctrl = False
                self.cmd = (0.0, 0.0)
                self.cmd_climb = 0.0

    def rtl_step(self, x: float, y: float, dt_s: float) -> tuple[float, float]:
        """RTL navigation (not the unicycle: a multicopter translates home, heading held)."""
        if self.is_px4:
            speed = self.params["MPC_XY_CRUISE"]
        else:
            speed = (self.params["RTL_SPEED"] or self.params["WPNAV_SPEED"]) / 100.0
        hx, hy = self.launch_xy
        dx, dy = hx - x, hy - y
        dist = math.hypot(dx, dy)
        step = speed * dt_s
        if dist <= step:
            self.rtl_landing = True
            return hx, hy
        return x + dx / dist * step, y + dy / dist * step

    def update_altitude(self, dt_s: float) -> None:
        """Vertical motion of one tick (after the planar step)."""
        alt0 = self.alt_m
        if self.armed:
            b = self.behaviour
            if self.takeoff_active:
                rate = (
                    self.params["MPC_TKO_SPEED"]
                    if self.is_px4
                    else self.params["WPNAV_SPEED_UP"] / 100.0
                )
                self.alt_m = min(self.alt_m + rate * dt_s, self.alt_target_m)
                if self.alt_m >= self.alt_target_m:
                    self.takeoff_active = False
                    if b == "takeoff":
                        self._enter_mode(self.p.hold_mode)
            elif b == "land" or (b == "rtl" and self.rtl_landing):
                rate = (
                    self.params["MPC_LAND_SPEED"]
                    if self.is_px4
                    else self.params["LAND_SPEED"] / 100.0
                )
                self.alt_m = max(self.alt_m - rate * dt_s, 0.0)
                if self.alt_m <= 0.0:
                    self._disarm()  # touchdown: both autopilots disarm after landing
            elif b == "offboard" or (b == "guided" and self.vel_ctrl):
                self.alt_m = max(self.alt_m + self.cmd_climb * dt_s, 0.0)
            self.in_air = self.armed and self.alt_m > 0.0
        self.climb_m_s = (self.alt_m - alt0) / dt_s

    # ------------------------------------------------------------------ telemetry
    def telemetry(self, link: str) -> list[bytes]:
        """Streamed messages due at the current tick on ``link``."""
        names = self.streams[link].due(self._now_us())
        return [self._pack(link, self._message(n)) for n in names]

    def _message(self, name: str):
        return getattr(self, "_msg_" + name.lower())()

    def _local_to_global(self, north: float, east: float) -> tuple[int, int]:
        lat0 = self.cfg.home_lat_deg
        lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
        lon = self.cfg.home_lon_deg + math.degrees(
            east / (EARTH_RADIUS_M * math.cos(math.radians(lat0)))
        )
        return round(lat * 1e7), round(lon * 1e7)

    def _ned(self):
        """(north, east, yaw) of the current tick (cached: the state changes only per tick)."""
        tick = self.sim.tick
        if self._ned_tick != tick:
            x, y, th = self.sim.state.pose[self.index].tolist()
            self._ned_cached = paper_to_ned(x, y, th)
            inc = self.sim.last_increment[self.index].tolist()
            dt = self.cfg.dt_s
            self._ned_vel_cached = (inc[1] / dt, inc[0] / dt, -inc[2] / dt)
            self._ned_tick = tick
        return self._ned_cached

    def _ned_velocity(self) -> tuple[float, float, float]:
        """(v_north, v_east, yaw rate) over the last step: the true increment / T."""
        self._ned()
        return self._ned_vel_cached

    def _msg_heartbeat(self):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        b = self.behaviour
        if self.is_px4:
            if b in ("takeoff", "land", "rtl", "offboard") or self.mode == "AUTO.LOITER":
                base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
            else:
                base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if self.mode in ("GUIDED", "LOITER", "RTL", "POSHOLD", "BRAKE"):
                base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, self.p.autopilot, base, self.p.custom_mode(self.mode), status, 3
        )

    def _msg_local_position_ned(self):
        north, east, _ = self._ned()
        vn, ve, _ = self._ned_velocity()
        return M.MAVLink_local_position_ned_message(
            self.sim.stamp_ms, north, east, -self.alt_m, vn, ve, -self.climb_m_s
        )

    def _msg_attitude(self):
        _, _, yaw = self._ned()
        _, _, yawspeed = self._ned_velocity()
        return M.MAVLink_attitude_message(self.sim.stamp_ms, 0.0, 0.0, yaw, 0.0, 0.0, yawspeed)

    def _msg_global_position_int(self):
        north, east, yaw = self._ned()
        vn, ve, _ = self._ned_velocity()
        lat, lon = self._local_to_global(north, east)
        hdg = round(math.degrees(yaw) % 360.0 * 100.0) % 36000
        return M.MAVLink_global_position_int_message(
            self.sim.stamp_ms,
            lat,
            lon,
            round((self.cfg.home_alt_m + self.alt_m) * 1000.0),
            round(self.alt_m * 1000.0),
            _clip16(vn * 100.0),
            _clip16(ve * 100.0),
            _clip16(-self.climb_m_s * 100.0),
            hdg,
        )

    def _msg_sys_status(self):
        sensors = 1 | 2 | 4 | 8 | 32  # gyro, accel, mag, baro, GPS
        return M.MAVLink_sys_status_message(
            sensors, sensors, sensors, 0, 12600, -1, 100, 0, 0, 0, 0, 0, 0
        )

    def _msg_system_time(self):
        return M.MAVLink_system_time_message(
            self.sim.start_unix_us + self._now_us(), self.sim.stamp_ms
        )

    def _msg_extended_sys_state(self):
        if self.takeoff_active and self.armed:
            landed = M.MAV_LANDED_STATE_TAKEOFF
        elif not self.in_air:
            landed = M.MAV_LANDED_STATE_ON_GROUND
        elif self.behaviour == "land" or self.rtl_landing:
            landed = M.MAV_LANDED_STATE_LANDING
        else:
            landed = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, landed)

    def _msg_home_position(self):
        hx, hy = self.launch_xy
        north, east, _ = paper_to_ned(hx, hy, 0.0)
        lat, lon = self._local_to_global(north, east)
        return M.MAVLink_home_position_message(
            lat,
            lon,
            round(self.cfg.home_alt_m * 1000.0),
            north,
            east,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self._now_us(),
        )

    def _msg_autopilot_version(self):
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        )
        return M.MAVLink_autopilot_version_message(
            caps, self.p.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid
        )

    def _param_value(self, name: str):
        return M.MAVLink_param_value_message(
            name.encode(),
            self.params[name],
            M.MAV_PARAM_TYPE_REAL32,
            len(self.param_names),
            self.param_names.index(name),
        )


def vehicle_wind(spec: WindSpec, index: int, dt_s: float) -> Wind:
    """Vehicle ``index``'s own wind: its turbulence stream is ``default_rng([seed, index])``,
    the same row a batched reference simulation draws for that vehicle (Wind.build ids)."""
    return Wind.build(spec, 1, dt_s, ids=(index,))


def _finite_int(x: float) -> int | None:
    """int(x) for a finite float parameter, None for NaN / ±inf (which int() cannot take)."""
    return int(x) if math.isfinite(x) else None


def _clip16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


_HANDLERS = {
    "HEARTBEAT": SimVehicle._on_heartbeat,
    "COMMAND_LONG": SimVehicle._on_command_long,
    "COMMAND_INT": SimVehicle._on_command_int,
    "SET_MODE": SimVehicle._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": SimVehicle._on_setpoint,
    "PARAM_REQUEST_LIST": SimVehicle._on_param_request_list,
    "PARAM_REQUEST_READ": SimVehicle._on_param_request_read,
    "PARAM_SET": SimVehicle._on_param_set,
    "TIMESYNC": SimVehicle._on_timesync,
    "PING": SimVehicle._on_ping,
    "REQUEST_DATA_STREAM": SimVehicle._on_request_data_stream,
}
