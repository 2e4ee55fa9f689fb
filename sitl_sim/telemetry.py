"""Telemetry of one simulated autopilot (a mixin of ``SimVehicle``): the messages it streams
and sends on request, built from the simulator's state of the current tick."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from sitl_sim.mav import EARTH_RADIUS_M, FAST_TX, M, ProtocolVersionMessage
from swarm_common.frames import paper_to_ned

if TYPE_CHECKING:
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object

# SYS_STATUS sensors (present = enabled = healthy here): gyro, accel, mag, baro, GPS, angular
# rate / attitude / yaw / z / xy control, motor outputs, AHRS, battery, prearm check
_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)
_FENCE = M.MAV_SYS_STATUS_GEOFENCE
# EKF_STATUS_REPORT flags of a healthy, GPS-aided EKF (what DroneKit's is_armable reads)
_EKF_FLAGS = (
    M.EKF_ATTITUDE
    | M.EKF_VELOCITY_HORIZ
    | M.EKF_VELOCITY_VERT
    | M.EKF_POS_HORIZ_REL
    | M.EKF_POS_HORIZ_ABS
    | M.EKF_POS_VERT_ABS
    | M.EKF_PRED_POS_HORIZ_REL
    | M.EKF_PRED_POS_HORIZ_ABS
)
_ESTIMATOR_FLAGS = (
    M.ESTIMATOR_ATTITUDE
    | M.ESTIMATOR_VELOCITY_HORIZ
    | M.ESTIMATOR_VELOCITY_VERT
    | M.ESTIMATOR_POS_HORIZ_REL
    | M.ESTIMATOR_POS_HORIZ_ABS
    | M.ESTIMATOR_POS_VERT_ABS
    | M.ESTIMATOR_PRED_POS_HORIZ_REL
    | M.ESTIMATOR_PRED_POS_HORIZ_ABS
)
BATTERY_CELLS, CELL_V, CAPACITY_MAH, HOVER_A = 3, 4.2, 5000.0, 12.0  # a 3S pack, 12 A hover


SAMPLE_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE")  # what a lock-step client answers


class Telemetry(_Vehicle):
    """Message builders ``_msg_<name>``; expects ``SimVehicle``'s state attributes."""

    def resend_sample(self, link: str = "api") -> list[bytes]:
        """The current tick's LOCAL_POSITION_NED and ATTITUDE once more, for the streams that
        are on. Packed afresh (new sequence number and signature timestamp), so a signing
        client does not reject them as a replay."""
        st = self.streams[link]
        return [self._pack(link, self._message(n)) for n in SAMPLE_STREAMS if st.get(n) > 0]

    def telemetry(self, link: str) -> list[bytes]:
        """Streamed messages due at the current tick on ``link``, then pending STATUSTEXT.
        The lock-step sample (LOCAL_POSITION_NED, ATTITUDE) is packed on the fast path
        (``Channel.pack_fast``: the same bytes), the rest through pymavlink."""
        names = self.streams[link].due(self._now_us())
        box = self.outbox[link]
        if not names and not box:
            return []
        ch = self.channels[link]
        out = []
        for n in names:
            if n in FAST_TX:
                values = self._values(n)
                if values is not None:  # None: nothing to report this tick
                    out.append(ch.pack_fast(FAST_TX[n], values))
            else:
                msg = self._message(n)
                if msg is not None:  # None: nothing to report this tick
                    out.append(ch.pack(msg))
        if box:
            out.extend(ch.pack(t) for t in box)
            box.clear()
        if self.tlog is not None:
            self.tlog.write_many(link, out)
        return out

    def _values(self, name: str) -> tuple | None:
        """The field values of a fast-path message (``FAST_TX``), None if none is due."""
        if name == "ATTITUDE":
            return self._values_attitude()
        if name == "LOCAL_POSITION_NED":
            return self._values_local_position_ned()
        return self._values_position_target_local_ned()

    def _message(self, name: str):
        if name in FAST_TX:
            values = self._values(name)
            return None if values is None else FAST_TX[name].cls(*values)
        return getattr(self, "_msg_" + name.lower())()

    def _local_to_global(self, north: float, east: float) -> tuple[int, int]:
        lat0 = self.origin[0]
        lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
        lon = self.origin[1] + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return round(lat * 1e7), round(lon * 1e7)

    def _ned(self) -> tuple[float, float, float]:
        """(north, east, yaw) of the current tick (SitlCore.ned: once per tick for all)."""
        return self.sim.ned()[0][self.index]

    def _ned_velocity(self) -> tuple[float, float, float]:
        """(v_north, v_east, yaw rate) over the last step: the true increment / T."""
        return self.sim.ned()[1][self.index]

    def _msg_heartbeat(self):
        base = self.p.mode_flags[self.mode]
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, self.p.autopilot, base, self.p.custom_mode(self.mode), status, 3
        )

    def _values_local_position_ned(self) -> tuple:
        """LOCAL_POSITION_NED's fields: time_boot_ms, x, y, z (NED m), vx, vy, vz (m/s)."""
        north, east, _ = self._ned()
        vn, ve, _ = self._ned_velocity()
        return (self.sim.stamp_ms - self.boot_ms, north, east, -self.alt_m, vn, ve, -self.climb_m_s)

    def _msg_local_position_ned(self):
        return M.MAVLink_local_position_ned_message(*self._values_local_position_ned())

    def _values_attitude(self) -> tuple:
        """ATTITUDE's fields: time_boot_ms, roll, pitch, yaw (rad, cw from north), rates."""
        _, _, yaw = self._ned()
        _, _, yawspeed = self._ned_velocity()
        return (self.sim.stamp_ms - self.boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, yawspeed)

    def _msg_attitude(self):
        return M.MAVLink_attitude_message(*self._values_attitude())

    def _values_position_target_local_ned(self) -> tuple | None:
        """POSITION_TARGET_LOCAL_NED's fields: the velocity setpoint the plant flew over the
        step that ended at this tick, as ArduPilot and PX4 report theirs: MAV_FRAME_LOCAL_NED,
        velocity + yaw rate (type_mask 1479), the body-forward speed turned to north/east at
        this tick's heading, yaw rate cw. None (not sent) if that step was not flown by a
        velocity setpoint (another mode, on the ground, the multicopter frame)."""
        flown = self.flown
        if flown is None:
            return None
        v, w, climb = flown
        _, _, yaw = self._ned()
        return (self.sim.stamp_ms - self.boot_ms, M.MAV_FRAME_LOCAL_NED, 0x05C7, 0.0, 0.0, 0.0,
                v * math.cos(yaw), v * math.sin(yaw), -climb, 0.0, 0.0, 0.0, 0.0, -w)  # fmt: skip

    def _msg_position_target_local_ned(self):
        values = self._values_position_target_local_ned()
        return None if values is None else M.MAVLink_position_target_local_ned_message(*values)

    def _msg_global_position_int(self):
        north, east, yaw = self._ned()
        vn, ve, _ = self._ned_velocity()
        lat, lon = self._local_to_global(north, east)
        hdg = round(math.degrees(yaw) % 360.0 * 100.0) % 36000
        return M.MAVLink_global_position_int_message(
            self.sim.stamp_ms - self.boot_ms,
            lat,
            lon,
            round((self.origin[2] + self.alt_m) * 1000.0),
            round(self.alt_m * 1000.0),
            _clip16(vn * 100.0),
            _clip16(ve * 100.0),
            _clip16(-self.climb_m_s * 100.0),
            hdg,
        )

    def _msg_sys_status(self):
        """Every sensor present, enabled and healthy but the geofence: present, enabled and
        healthy as the autopilot reports it (sitl_sim.fence.Fence.fence_sys_status; ArduPilot's
        GCS_Common.cpp reads AC_Fence::sys_status_*): unhealthy while breached, which MAVProxy
        announces as "fence breach"."""
        present, enabled, healthy = self.fence_sys_status()
        sensors = _SENSORS | (_FENCE if present else 0)
        on = _SENSORS | (_FENCE if enabled else 0)
        ok = _SENSORS | (_FENCE if healthy else 0)
        v_mv, a_ca, pct = self._battery()
        return M.MAVLink_sys_status_message(sensors, on, ok, 0, v_mv, a_ca, pct, 0, 0, 0, 0, 0, 0)

    def _battery(self) -> tuple[int, int, int]:
        """(voltage mV, current cA, remaining %): a 3S pack drawing HOVER_A while armed."""
        used_mah = self.energy_mah
        pct = max(0, round(100.0 * (1.0 - used_mah / CAPACITY_MAH)))
        volts = BATTERY_CELLS * (3.5 + (CELL_V - 3.5) * pct / 100.0)
        amps = HOVER_A if self.armed else 0.5
        return round(volts * 1000), round(amps * 100), pct

    def _msg_battery_status(self):
        v_mv, a_ca, pct = self._battery()
        cells = [v_mv // BATTERY_CELLS] * BATTERY_CELLS + [65535] * (10 - BATTERY_CELLS)
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            32767,
            cells,
            a_ca,
            round(self.energy_mah),
            -1,
            pct,
        )

    def _msg_gps_raw_int(self):
        """A 3D fix with 10 satellites at the true position (HDOP 0.8, VDOP 1.2)."""
        north, east, _ = self._ned()
        vn, ve, _ = self._ned_velocity()
        lat, lon = self._local_to_global(north, east)
        cog = math.degrees(math.atan2(ve, vn)) % 360.0 if math.hypot(vn, ve) > 0.1 else 0.0
        return M.MAVLink_gps_raw_int_message(
            self._now_us(),
            M.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            round((self.origin[2] + self.alt_m) * 1000.0),
            80,
            120,
            _speed_cm_s(math.hypot(vn, ve)),
            round(cog * 100.0) % 36000,
            10,
        )

    def _msg_vfr_hud(self):
        """Air speed = ground speed (no air-data model), heading degrees, throttle %."""
        _, _, yaw = self._ned()
        vn, ve, _ = self._ned_velocity()
        speed = math.hypot(vn, ve)
        heading = round(math.degrees(yaw)) % 360
        throttle = 50 if self.in_air else 0
        return M.MAVLink_vfr_hud_message(
            speed, speed, heading, throttle, self.origin[2] + self.alt_m, self.climb_m_s
        )

    def _msg_ekf_status_report(self):
        return M.MAVLink_ekf_status_report_message(_EKF_FLAGS, 0.02, 0.02, 0.02, 0.01, 0.0)

    def _msg_estimator_status(self):
        return M.MAVLink_estimator_status_message(
            self._now_us(), _ESTIMATOR_FLAGS, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.5, 0.5
        )

    def _msg_protocol_version(self):
        return ProtocolVersionMessage(200, 100, 200)  # MAVLink 2 spoken, 1 understood

    def _msg_system_time(self):
        return M.MAVLink_system_time_message(
            self.sim.start_unix_us + self._now_us(), self.sim.stamp_ms - self.boot_ms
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
            round(self.home_alt_m * 1000.0),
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
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT  # MISSION_ITEM taken too (both do)
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
            | (M.MAV_PROTOCOL_CAPABILITY_FTP if self.p.mavftp else 0)  # only where served
            | (
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                if self.p.param_bytewise  # PX4; ArduPilot casts, its values are floats
                else M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            )
        )
        return M.MAVLink_autopilot_version_message(
            caps, self.p.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid
        )

    def _param_value(self, name: str):
        return M.MAVLink_param_value_message(
            name.encode(),
            self.encode_param(name),
            self.param_types[name],
            len(self.param_names),
            self.param_index[name],
        )


def _clip16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


def _speed_cm_s(speed_m_s: float) -> int:
    """A uint16 speed field in cm/s: 65535 means unknown, so a vehicle flying faster than the
    field can say (a diverged swarm with no speed limit) reports 655.34 m/s, never a crash."""
    if not math.isfinite(speed_m_s):
        return 65535
    return max(0, min(65534, round(speed_m_s * 100.0)))
