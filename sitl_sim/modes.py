"""The mode / arming state machine and the vertical and RTL motion of one autopilot (a mixin
of ``SimVehicle``). What differs between ArduCopter and PX4 is data in sitl_sim.personality."""

from __future__ import annotations

import math

from sitl_sim.mav import M, finite_int
from sitl_sim.personality import ACCEPTED, DENIED, FAILED, FORCE_MAGIC, UNSUPPORTED


class ModeMachine:
    """Modes, arming, takeoff, failsafes; expects ``SimVehicle``'s state attributes."""

    def _arm_disarm(self, p1: float, p2: float) -> int:
        force = finite_int(p2) == FORCE_MAGIC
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
        base = finite_int(p1)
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
