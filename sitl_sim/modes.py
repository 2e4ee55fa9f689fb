"""The mode / arming state machine, takeoff, failsafes and the vertical motion of one
autopilot (a mixin of ``SimVehicle``). What differs between ArduCopter and PX4 is data in
sitl_sim.personality; this code reads it and never asks which autopilot it is."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, cast

from sitl_sim.mav import M, finite_int
from sitl_sim.personality import ACCEPTED, DENIED, FORCE_MAGIC

if TYPE_CHECKING:
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object

_CRITICAL, _WARNING, _INFO = M.MAV_SEVERITY_CRITICAL, M.MAV_SEVERITY_WARNING, M.MAV_SEVERITY_INFO


class ModeMachine(_Vehicle):
    """Modes, arming, takeoff, failsafes; expects ``SimVehicle``'s state attributes."""

    def _arm_disarm(self, p1: float, p2: float) -> int:
        force = finite_int(p2) == FORCE_MAGIC
        if p1 == 1.0:
            if self.armed:
                return ACCEPTED
            if not force and self.mode not in self.p.arm_modes:
                self.say(_CRITICAL, "arm_mode", mode=self.mode)
                return self.p.refuse
            if not force and self.behaviour == "offboard" and not self._offboard_stream_ok():
                self.say(_CRITICAL, "arm_mode", mode=self.mode)
                return self.p.refuse
            self.armed = True
            return ACCEPTED
        if p1 == 0.0:
            if not self.armed:
                return ACCEPTED
            if self.in_air and not force:
                self.say(_CRITICAL, "disarm_in_air")
                return self.p.refuse
            self._disarm()
            return ACCEPTED
        return self.p.bad_arm_param

    def _disarm(self) -> None:
        self.armed = False
        self.in_air = False
        self.alt_m = 0.0
        self.takeoff_active = False
        self.vel_ctrl = False
        self.rtl_landing = False
        self.cmd = (0.0, 0.0)
        self.cmd_climb = 0.0
        self.mc_vel = (0.0, 0.0)
        self.mc_acc = (0.0, 0.0)
        self.clear_targets()

    def _do_set_mode(self, p1: float, p2: float, p3: float) -> int:
        base = finite_int(p1)
        if base is None or not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        return self._set_mode(self.p.mode_from_command(p2, p3))

    def _set_mode(self, mode: str | None) -> int:
        if mode is None:
            return self.p.refuse
        if self.p.behaviour[mode] == "offboard" and not self._offboard_stream_ok():
            self.say(_CRITICAL, "mode_failed", mode=mode, reason="no setpoints")
            return self.p.refuse
        if self.p.behaviour[mode] == "mission" and not self.mission_startable():
            self.say(_WARNING, "mode_failed", mode=mode, reason="no mission")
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
        self.clear_targets()
        b = self.behaviour
        if b == "takeoff":
            # a personality with a takeoff mode names its takeoff altitude parameter (PX4)
            alt_param = cast(str, self.p.takeoff_alt_param)
            self.alt_target_m = max(self.params[alt_param], self.alt_m)
            self.takeoff_active = True
        elif b == "offboard" and self.multicopter and self.pending_sp is not None:
            self.apply_setpoint(self.pending_sp)
        elif b == "offboard" and self.sp is not None:
            v, w, climb = self.sp
            self.cmd = (v, w)
            self.cmd_climb = climb
        elif b == "mission":
            self.mission_begin()

    def _offboard_stream_ok(self) -> bool:
        """PX4's offboard signal: the newest setpoint is younger than COM_OF_LOSS_T (simulated
        time), as commander's OffboardChecks decides (offboardCheck.cpp ``data_is_recent``);
        one setpoint is enough, so a client that sets one and switches at once (MAVSDK's
        ``set_velocity_body`` then ``offboard.start()``) gets OFFBOARD, as on PX4 SITL."""
        if not self.sp_times:
            return False
        timeout_us = self.params[self.p.setpoint_timeout_param] * 1e6
        return self._now_us() - self.sp_times[-1] < timeout_us

    def _takeoff(self, p7: float) -> int:
        """NAV_TAKEOFF. PX4 (``takeoff_mode``): from any mode to AUTO.TAKEOFF, param7 AMSL,
        never below MIS_TAKEOFF_ALT above home (navigator/takeoff.cpp: says so, critical when
        the request was more than 0.1 m lower, info when there was none). ArduCopter: in a
        takeoff mode, armed and landed, param7 above home, > 0 (else FAILED)."""
        p = self.p
        if p.takeoff_mode is not None:
            if self.behaviour in ("land", "rtl") and self.in_air:
                return p.refuse
            floor = self.params[cast(str, p.takeoff_alt_param)]  # set with takeoff_mode
            if math.isfinite(p7):
                alt = p7 - self.origin[2] if p.takeoff_alt_amsl else p7
                if alt < floor - 0.1:
                    self.say(_CRITICAL, "takeoff_min_alt", alt=floor)
                alt = max(alt, floor)
            else:
                self.say(_INFO, "takeoff_min_alt", alt=floor)
                alt = floor
            self._enter_mode(p.takeoff_mode)
            self.alt_target_m = max(alt, self.alt_m)
            self.takeoff_active = True
            return ACCEPTED
        if not (self.armed and self.mode in p.takeoff_modes and not self.in_air):
            reason = "not armed" if not self.armed else "already flying" if self.in_air else "mode"
            self.say(_WARNING, "takeoff_failed", reason=reason)
            return p.refuse
        if not (math.isfinite(p7) and p7 > 0):
            self.say(_WARNING, "takeoff_failed", reason="bad altitude")
            return p.refuse
        self.alt_target_m = float(p7)
        self.takeoff_active = True
        return ACCEPTED

    def _failsafes(self) -> None:
        """Setpoint loss: OFFBOARD -> the hold mode (PX4 COM_OF_LOSS_T); GUIDED velocity
        control -> stop and hold (ArduCopter GUID_TIMEOUT; a position target never expires)."""
        now = self._now_us()
        b = self.behaviour
        timeout = self.params[self.p.setpoint_timeout_param] * 1e6
        lost = self.last_sp_us is None or now - self.last_sp_us > timeout
        if b == "offboard" and lost:
            self.counters["offboard_loss"] += 1
            self.say(_CRITICAL, "offboard_loss")
            self._enter_mode(self.p.hold_mode)
        elif b == "guided" and self.vel_ctrl and lost:
            if self.multicopter and self.vel_sp is None and self.pos_sp is not None:
                return  # flying to a position target
            self.counters["guided_timeout"] += 1
            self.vel_ctrl = False
            self.cmd = (0.0, 0.0)
            self.cmd_climb = 0.0
            self.vel_sp = None
            self.hold_xy = None

    def update_altitude(self, dt_s: float) -> None:
        """Vertical motion of one tick (after the planar step)."""
        alt0 = self.alt_m
        if self.armed:
            b = self.behaviour
            if self.takeoff_active:
                rate = self.p.speed(self.params, "climb")
                self.alt_m = min(self.alt_m + rate * dt_s, self.alt_target_m)
                if self.alt_m >= self.alt_target_m:
                    self.takeoff_active = False
                    if b == "takeoff":
                        self._enter_mode(self.p.hold_mode)
                    elif b == "mission":
                        self.mission_arrived()
            elif b == "land" or (b == "rtl" and self.rtl_landing) or self.mission_landing():
                rate = self.p.speed(self.params, "land")
                self.alt_m = max(self.alt_m - rate * dt_s, 0.0)
                if self.alt_m <= 0.0:
                    self._disarm()  # touchdown: both autopilots disarm after landing
                    self.mission_landed()
            elif self.alt_sp is not None and b in ("guided", "offboard", "mission", "hold"):
                # "hold" has a height target only from DO_REPOSITION (PX4's Hold at its alt)
                up = self.p.speed(self.params, "climb")
                down = self.p.speed(self.params, "descent")
                rate = max(-down, min(up, (self.alt_sp - self.alt_m) * 1.0))
                self.alt_m = max(self.alt_m + rate * dt_s, 0.0)
            elif b == "offboard" or (b == "guided" and self.vel_ctrl):
                self.alt_m = max(self.alt_m + self.cmd_climb * dt_s, 0.0)
            self.in_air = self.armed and self.alt_m > 0.0
        self.climb_m_s = (self.alt_m - alt0) / dt_s
        self.energy_mah += (12.0 if self.armed else 0.5) * dt_s / 3.6  # A s -> mAh
