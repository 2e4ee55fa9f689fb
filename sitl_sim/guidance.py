"""Where the vehicle is going: setpoints, position targets, yaw, and the per-tick motion of
both frames (a mixin of ``SimVehicle``).

Multicopter setpoints (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT), as ArduCopter GUIDED and
PX4 OFFBOARD read them. type_mask bits (MAVLink POSITION_TARGET_TYPEMASK): 1|2|4 ignore x, y, z
position, 8|16|32 ignore velocity, 64|128|256 ignore acceleration, 512 force, 1024 ignore yaw,
2048 ignore yaw rate. Position and velocity bits go all-or-none (the documented combinations:
position, velocity, position + velocity feed-forward, each with yaw or yaw rate); acceleration
is accepted and ignored (counted ``sp_accel_ignored``); a setpoint using neither position nor
velocity is dropped (``sp_unsupported_mask``). Frames: LOCAL_NED (absolute position, NED
velocity), LOCAL_OFFSET_NED (position offset from the vehicle, NED velocity), BODY_NED and
BODY_OFFSET_NED (offset and velocity rotated by the vehicle's yaw, yaw relative), and for
_GLOBAL_INT: GLOBAL_INT (altitude AMSL), GLOBAL_RELATIVE_ALT_INT and GLOBAL_TERRAIN_ALT_INT
(altitude above home; no terrain here). z positions set the altitude target, vz the climb.

Guided goto: MISSION_ITEM(_INT) with current = 2 (DroneKit's ``simple_goto``), PX4's
DO_REPOSITION; CONDITION_YAW (absolute or relative, rate in deg/s) and DO_CHANGE_SPEED
(ground speed, m/s) act on the current target. Speeds come from the personality's parameters
(WPNAV_SPEED / MPC_XY_CRUISE), limited by the vehicle's ``max_speed_m_s``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, cast

from sitl_sim import multicopter as mc
from sitl_sim.mav import EARTH_RADIUS_M, M
from swarm_common.frames import ned_to_paper, paper_to_ned

if TYPE_CHECKING:
    from sitl_sim.mav import Message
    from sitl_sim.parts import McSetpoint
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object

_POS_BITS, _VEL_BITS, _ACC_BITS = 0o7, 0o70, 0o700
_BODY_FRAMES = (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
_OFFSET_FRAMES = (M.MAV_FRAME_LOCAL_OFFSET_NED, *_BODY_FRAMES)
_GLOBAL_FRAMES = {
    M.MAV_FRAME_GLOBAL: "amsl",
    M.MAV_FRAME_GLOBAL_INT: "amsl",
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT: "rel",
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: "rel",
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT: "rel",
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: "rel",
}


class Guidance(_Vehicle):
    """Targets and motion; expects ``SimVehicle``'s state attributes."""

    def init_guidance(self) -> None:
        self.mc_vel = (0.0, 0.0)  # multicopter ground velocity (east, north) m/s
        self.mc_acc = (0.0, 0.0)  # and its last tick's acceleration, m/s²
        self.vel_sp: tuple[float, float] | None = None  # (east, north) m/s
        self.pos_sp: tuple[float, float] | None = None  # (east, north) m, paper frame
        self.yaw_sp: float | None = None  # paper θ target, rad
        self.yaw_rate_sp = 0.0  # paper w, rad/s (used when yaw_sp is None)
        self.yaw_max_rate: float | None = None  # CONDITION_YAW rate limit, rad/s
        self.speed_sp: float | None = None  # DO_CHANGE_SPEED, m/s
        self.alt_sp: float | None = None  # altitude target above home, m
        self.hold_xy: tuple[float, float] | None = None  # where hold modes hold
        self.pending_sp = None  # the latest setpoint not yet applied (see _take_setpoint)

    def clear_targets(self) -> None:
        """A new mode starts from the current state: no setpoint, hold where it is."""
        self.vel_sp = self.pos_sp = self.yaw_sp = self.alt_sp = None
        self.yaw_rate_sp = 0.0
        self.yaw_max_rate = None
        self.hold_xy = None

    # ------------------------------------------------------------------ geometry
    def pose(self) -> tuple[float, float, float]:
        """Paper-frame (x east, y north, θ) of the current tick."""
        x, y, th = self.sim.state.pose[self.index].tolist()
        return x, y, th

    def global_to_paper(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(lat, lon) -> paper (x east, y north) metres from the simulator's home."""
        lat0 = self.origin[0]
        north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
        east = (
            math.radians(lon_deg - self.origin[1]) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        )
        return east, north

    def cruise_speed(self, role: str = "cruise") -> float:
        s = (
            self.speed_sp
            if (self.speed_sp and role == "cruise")
            else self.p.speed(self.params, role)
        )
        return min(s, self.limits.max_speed_m_s)

    # ------------------------------------------------------------------ setpoints
    def setpoint_local(self, m: Message) -> bool | None:
        """A multicopter SET_POSITION_TARGET_LOCAL_NED: True if it steers the vehicle now,
        False if valid but not applied in this mode (kept for OFFBOARD), None if dropped."""
        frame = m.coordinate_frame
        if frame not in self.p.velocity_frames:
            self.counters["sp_bad_frame"] += 1
            return None
        _, _, th = self.pose()
        yaw = paper_to_ned(0.0, 0.0, th)[2]
        pos = vel = None
        mask = m.type_mask
        if not mask & _POS_BITS:
            n, e = m.x, m.y
            if frame in _BODY_FRAMES:
                n, e = _rotate(n, e, yaw)
            if frame in _OFFSET_FRAMES:
                x, y, _ = self.pose()
                pos = (x + e, y + n, self.alt_m - m.z)
            else:
                pos = (e, n, -m.z)
        if not mask & _VEL_BITS:
            n, e = m.vx, m.vy
            if frame in _BODY_FRAMES:
                n, e = _rotate(n, e, yaw)
            vel = (e, n, -m.vz)
        return self._take_setpoint(m, mask, pos, vel, frame in _BODY_FRAMES, yaw)

    def setpoint_global(self, m: Message) -> bool | None:
        """A multicopter SET_POSITION_TARGET_GLOBAL_INT (results as ``setpoint_local``)."""
        kind = _GLOBAL_FRAMES.get(m.coordinate_frame)
        if kind is None:
            self.counters["sp_bad_frame"] += 1
            return None
        mask = m.type_mask
        pos = vel = None
        if not mask & _POS_BITS:
            e, n = self.global_to_paper(m.lat_int / 1e7, m.lon_int / 1e7)
            alt = m.alt - self.origin[2] if kind == "amsl" else m.alt
            pos = (e, n, alt)
        if not mask & _VEL_BITS:
            vel = (m.vy, m.vx, -m.vz)
        yaw = paper_to_ned(0.0, 0.0, self.pose()[2])[2]
        return self._take_setpoint(m, mask, pos, vel, False, yaw)

    def _take_setpoint(self, m, mask, pos, vel, yaw_relative: bool, yaw_now: float):
        c = self.counters
        if (mask & _POS_BITS) not in (0, _POS_BITS) or (mask & _VEL_BITS) not in (0, _VEL_BITS):
            c["sp_unsupported_mask"] += 1
            return None
        if pos is None and vel is None:
            c["sp_unsupported_mask"] += 1
            return None
        vals = [*(pos or ()), *(vel or ())]
        if not mask & 1024:
            vals.append(m.yaw)
        if not mask & 2048:
            vals.append(m.yaw_rate)
        if not all(math.isfinite(v) for v in vals):
            c["sp_nonfinite"] += 1
            return None
        if (mask & _ACC_BITS) != _ACC_BITS:
            c["sp_accel_ignored"] += 1
        yaw_sp = None
        if not mask & 1024:
            yaw_sp = ned_to_paper(0.0, 0.0, m.yaw + (yaw_now if yaw_relative else 0.0))[2]
        sp = (pos, vel, yaw_sp, 0.0 if mask & 2048 else -m.yaw_rate)
        if not self.setpoints_apply():
            self.pending_sp = sp  # PX4: the stream that precedes OFFBOARD is flown on entry
            c["sp_not_applied"] += 1
            return False
        self.apply_setpoint(sp)
        c["sp_accepted"] += 1
        return True

    def apply_setpoint(self, sp: McSetpoint) -> None:
        """Make a decoded multicopter setpoint (pos, vel, yaw target, yaw rate) the target."""
        pos, vel, yaw_sp, yaw_rate = sp
        self.pos_sp = (pos[0], pos[1]) if pos is not None else None
        self.vel_sp = (vel[0], vel[1]) if vel is not None else None
        if pos is not None:
            self.alt_sp = max(pos[2], 0.0)
            self.cmd_climb = 0.0
        if vel is not None:
            self.cmd_climb = vel[2]
            if pos is None:
                self.alt_sp = None
        self.yaw_sp = yaw_sp
        self.yaw_max_rate = None
        self.yaw_rate_sp = yaw_rate

    def setpoints_apply(self) -> bool:
        """Whether a setpoint steers the vehicle now (else it is only recorded): OFFBOARD, or
        GUIDED once armed and airborne (or climbing: a setpoint then ends the takeoff)."""
        b = self.behaviour
        if b == "offboard":
            return True
        if b == "guided" and self.armed and (self.in_air or self.takeoff_active):
            self.takeoff_active = False  # a setpoint during the climb ends it (ArduCopter)
            self.vel_ctrl = True
            return True
        return False

    def goto(self, x: float, y: float, alt: float | None) -> None:
        """A guided position target (simple_goto, DO_REPOSITION): fly there and hold."""
        self.pos_sp = (x, y)
        self.vel_sp = None
        if alt is not None:
            self.alt_sp = max(alt, 0.0)
        self.cmd_climb = 0.0
        self.vel_ctrl = True
        self.takeoff_active = False
        self.last_sp_us = self._now_us()  # a goto never times out

    def condition_yaw(
        self, angle_deg: float, rate_deg_s: float, direction: float, rel: float
    ) -> None:
        """MAV_CMD_CONDITION_YAW: absolute (rel = 0) or relative (±, by direction) heading."""
        _, _, th = self.pose()
        yaw_now = paper_to_ned(0.0, 0.0, th)[2]
        if rel:
            sign = -1.0 if direction < 0 else 1.0  # -1: counter-clockwise
            yaw = yaw_now + sign * math.radians(angle_deg)
        else:
            yaw = math.radians(angle_deg)
        self.yaw_sp = ned_to_paper(0.0, 0.0, yaw)[2]
        self.yaw_max_rate = math.radians(rate_deg_s) if rate_deg_s > 0 else None

    # ------------------------------------------------------------------ per tick
    def nav_target(self) -> tuple[float, float, float] | None:
        """(x, y, speed) the vehicle flies to in its current mode, or None."""
        b = self.behaviour
        if b == "rtl" and not self.rtl_landing:
            return (*self.launch_xy, self.cruise_speed("rtl"))
        if b == "mission":
            t = self.mission_target()
            if t is not None:
                return (t[0], t[1], self.cruise_speed())
        return None

    def translate_target(self) -> tuple[float, float, float] | None:
        """Unicycle frame: the target it translates to (RTL, missions), heading held."""
        return self.nav_target()

    def rtl_step(self, x: float, y: float, dt_s: float) -> tuple[float, float]:
        """Unicycle navigation (not the unicycle: a multicopter translates to the target
        in a straight line, heading held)."""
        # plan() asks for the RTL kind only when there is a target
        tx, ty, speed = cast(tuple[float, float, float], self.translate_target())
        dx, dy = tx - x, ty - y
        dist = math.hypot(dx, dy)
        step = speed * dt_s
        if dist <= step:
            self.arrived()
            return tx, ty
        return x + dx / dist * step, y + dy / dist * step

    def arrived(self) -> None:
        """The vehicle reached its navigation target this tick."""
        if self.behaviour == "rtl":
            self.rtl_landing = True
        elif self.behaviour == "mission":
            self.mission_arrived()

    def mc_desired(self) -> tuple[tuple[float, float], float]:
        """Multicopter: desired ground velocity (east, north) and yaw rate w for this tick
        (the plant applies the vehicle's speed and yaw-rate limits)."""
        x, y, th = self.pose()
        b = self.behaviour
        v_des = (0.0, 0.0)
        target = self.nav_target()
        lim, prm = self.plant_limits()  # position targets brake within the loop's limits
        brake = (lim.max_accel_m_s2, lim.max_jerk_m_s3, prm.velocity_lag_s)
        if target is not None:
            v_des = mc.position_to_velocity(x, y, target[0], target[1], target[2], *brake)
            if math.hypot(target[0] - x, target[1] - y) < self.accept_radius():
                self.hold_xy = (target[0], target[1])  # then hold (and land) on the target
                self.arrived()
        elif self.velocity_controlled and (self.pos_sp is not None or self.vel_sp is not None):
            if self.pos_sp is not None:
                v_des = mc.position_to_velocity(x, y, *self.pos_sp, self.cruise_speed(), *brake)
            if self.vel_sp is not None:
                v_des = (v_des[0] + self.vel_sp[0], v_des[1] + self.vel_sp[1])
        elif b != "offboard" or not self.vel_ctrl:
            if self.hold_xy is None:
                self.hold_xy = (x, y)
            v_des = mc.position_to_velocity(x, y, *self.hold_xy, self.cruise_speed(), *brake)
        if self.yaw_sp is not None:
            rate = self.yaw_max_rate or self.p.speed(self.params, "yaw")
            w = mc.yaw_rate_to_target(th, self.yaw_sp, rate)
        elif self.velocity_controlled:
            w = self.yaw_rate_sp
        else:
            w = 0.0
        return v_des, w

    def accept_radius(self) -> float:
        """Waypoint reached within: the mission item's param2 if given, else the parameter."""
        item_r = self.item_accept_radius() if self.behaviour == "mission" else 0.0
        return max(item_r or self.p.speed(self.params, "accept_radius"), 0.05)

    def mc_wind(self, tick: int) -> tuple[float, float]:
        """Multicopter: the air velocity (east, north) m/s at tick ``tick``. With
        ``wind_epoch = "first_setpoint"`` the air is still until the first velocity-controlled
        tick and k counts from there (as the unicycle's wind index: a swarm that starts
        together meets the same gusts, and its hover before the start is exactly still)."""
        if self.cfg.wind_epoch == "first_setpoint":
            if self.epoch_tick is None:
                return 0.0, 0.0
            tick = tick - self.epoch_tick
        self.last_k = tick
        w = self.wind.at(tick)[0]
        return float(w[0]), float(w[1])

    def rigid_body_advance(
        self, dt_s: float, tick: int
    ) -> tuple[tuple[float, float, float], float]:
        """Frame "rotorpy": this tick's desired velocity and yaw rate (the same guidance, the
        vehicle's speed and yaw-rate limits applied) flown by rotorpy's quadrotor and SE3
        controller (swarm_common.rotorpy_plant), created at the pose when the vehicle gets
        airborne. Returns the new pose and the forward speed."""
        (ve, vn), w = self.mc_desired()
        wind = self.mc_wind(tick)
        lims = self.plant_limits()[0]
        lim = lims.max_speed_m_s
        speed = math.hypot(ve, vn)
        if speed > lim:
            ve, vn = ve * lim / speed, vn * lim / speed
        w = max(-lims.max_yaw_rate_rad_s, min(lims.max_yaw_rate_rad_s, w))
        if self.rigid_body is None or self.rigid_body_tick != tick - 1:
            from swarm_common.rotorpy_plant import RotorpyVehicle  # the optional extra

            self.rigid_body = RotorpyVehicle(self.pose(), self.mc_vel, self.alt_m)
        self.rigid_body_tick = tick
        pose, self.mc_vel = self.rigid_body.step(
            (ve, vn), w, self.alt_m, self.climb_m_s, wind, dt_s
        )
        th = pose[2]
        return pose, self.mc_vel[0] * math.cos(th) + self.mc_vel[1] * math.sin(th)


def _rotate(fwd: float, right: float, yaw: float) -> tuple[float, float]:
    """Body (forward, right) at yaw (cw from north) -> (north, east)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * fwd - s * right, s * fwd + c * right
