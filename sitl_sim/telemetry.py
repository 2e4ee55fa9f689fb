"""Telemetry of one simulated autopilot (a mixin of ``SimVehicle``): the messages it streams
and sends on request, built from the simulator's state of the current tick."""

from __future__ import annotations

import math

from sitl_sim.mav import M
from swarm_common.frames import paper_to_ned

EARTH_RADIUS_M = 6378137.0


class Telemetry:
    """Message builders ``_msg_<name>``; expects ``SimVehicle``'s state attributes."""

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


def _clip16(x: float) -> int:
    return max(-32768, min(32767, round(x)))
