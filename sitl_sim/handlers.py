"""MAVLink message handlers of one simulated autopilot (a mixin of ``SimVehicle``).

Each ``_on_<message>`` takes one decoded, signature-checked message and returns the reply
messages (unpacked); ``HANDLERS`` maps message names to them. Commands (COMMAND_LONG /
COMMAND_INT) are dispatched by ``_command``; what they do to modes and arming lives in
``sitl_sim.modes``.
"""

from __future__ import annotations

import math

from sitl_sim.mav import M, finite_int
from sitl_sim.personality import ACCEPTED, DENIED, FAILED, UNSUPPORTED
from sitl_sim.streams import DATA_STREAMS, ID_TO_NAME, STREAMABLE
from swarm_common.frames import (
    body_velocity_to_paper,
    ned_velocity_to_body,
    paper_to_ned,
    yaw_rate_to_w,
)
from swarm_common.wind import WIND_KINDS, Wind, WindSpec

_WIND_TYPES = {-1: None, **dict(enumerate(WIND_KINDS))}  # 0 none, 1 paper, ... 5 turbulence
_FRAMES_LOCAL = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED)


class Handlers:
    """Message handlers; expects the state attributes of ``sitl_sim.autopilot.SimVehicle``."""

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
            name = ID_TO_NAME.get(finite_int(p[0]))
            if name in STREAMABLE:
                iv = self.streams[link].get(name)
                extra.append(M.MAVLink_message_interval_message(int(p[0]), iv if iv else -1))
                result = ACCEPTED
            else:
                result = FAILED
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            name = ID_TO_NAME.get(finite_int(p[0]))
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
        if self.lockstep and self.answered_tick == sim.tick and m.time_boot_ms != sim.stamp_ms:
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
        stamped = self.lockstep and m.time_boot_ms == self.sim.stamp_ms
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
        elif self.lockstep:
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
        if name == "SIM_LOCKSTEP":
            self.lockstep = m.param_value >= 0.5
            self.params[name] = 1.0 if self.lockstep else 0.0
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
        names = STREAMABLE[1:] if m.req_stream_id == 0 else DATA_STREAMS.get(m.req_stream_id)
        if not names:
            self.counters["stream_unknown"] += 1
            return []
        rate = m.req_message_rate if m.start_stop else 0
        for n in names:
            self.streams[link].set(n, round(1e6 / rate) if rate > 0 else -1, self._now_us())
        return []

    # ------------------------------------------------------------------ command logic
    def _set_interval(self, link: str, p1: float, p2: float) -> int:
        name = ID_TO_NAME.get(finite_int(p1))
        interval_us = finite_int(p2)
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


def vehicle_wind(spec: WindSpec, index: int, dt_s: float) -> Wind:
    """Vehicle ``index``'s own wind: its turbulence stream is ``default_rng([seed, index])``,
    the same row a batched reference simulation draws for that vehicle (Wind.build ids)."""
    return Wind.build(spec, 1, dt_s, ids=(index,))


HANDLERS = {
    "HEARTBEAT": Handlers._on_heartbeat,
    "COMMAND_LONG": Handlers._on_command_long,
    "COMMAND_INT": Handlers._on_command_int,
    "SET_MODE": Handlers._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": Handlers._on_setpoint,
    "PARAM_REQUEST_LIST": Handlers._on_param_request_list,
    "PARAM_REQUEST_READ": Handlers._on_param_request_read,
    "PARAM_SET": Handlers._on_param_set,
    "TIMESYNC": Handlers._on_timesync,
    "PING": Handlers._on_ping,
    "REQUEST_DATA_STREAM": Handlers._on_request_data_stream,
}
