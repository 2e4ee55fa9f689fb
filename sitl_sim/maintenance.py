"""What a ground station does to a vehicle on the ground (a mixin of ``SimVehicle``):
reboot, the preflight calibrations, the version banner, setting home, and the RC inputs
with their overrides.

- MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 = 1: acknowledged, then the vehicle comes back as
  after a power cycle at the next tick: disarmed, in the boot mode, on the ground where it
  stood, home there, message intervals at their defaults, ``time_boot_ms`` from 0 again;
  parameters and the stored mission, fence and rally kept (both autopilots keep them in
  storage). Refused while armed (ArduPilot FAILED, PX4 DENIED); any other param1
  (shutdown, bootloader) is UNSUPPORTED here.
- MAV_CMD_PREFLIGHT_CALIBRATION (gyro, barometer, accelerometer full / simple, board level)
  and ArduPilot's MAV_CMD_DO_START_MAG_CAL: acknowledged ACCEPTED on the ground with the
  personality's STATUSTEXT (``Personality.calibration_texts``); refused while armed. There is
  no sensor to calibrate, so a calibration that waits for the vehicle to be turned
  (accelerometer full, compass) stays at its first prompt, as a stationary SITL's does.
- MAV_CMD_DO_SEND_BANNER: the personality's banner texts (ArduPilot; PX4 has no such
  command: UNSUPPORTED).
- MAV_CMD_DO_SET_HOME: param1 = 1 the current position, else lat, lon (param5/6, deg) and
  alt (param7, m AMSL); home moves (RTL, the fence's circle, HOME_POSITION and ArduPilot's
  mission item 0 follow); more than 50 km from the local origin is FAILED (ArduPilot's
  ``far_from_EKF_origin``). Heights above home stay measured from the origin's altitude.
- RC_CHANNELS: 18 channels (sticks centred at 1500 µs, throttle at 1000, channels 17-18
  unused, 0), what an RC receiver in SITL gives; RC_CHANNELS_OVERRIDE from the GCS system
  (SYSID_MYGCS on ArduPilot) replaces channels (0 releases channel 1-8, UINT16_MAX leaves
  one alone; channel 9-18: 0 and UINT16_MAX leave it alone, UINT16_MAX - 1 releases) until
  RC_OVERRIDE_TIME s pass without a new override (ArduPilot's RC_Channel::has_override).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from sitl_sim.mav import M, Message
from sitl_sim.personality import ACCEPTED, FAILED, UNSUPPORTED

if TYPE_CHECKING:
    from sitl_sim.commands import CommandParams
    from sitl_sim.handlers import Handler
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object

RC_COUNT = 18  # channels RC_CHANNELS carries
RC_INPUTS = 16  # channels the SITL's receiver has (the rest are reported 0)
RC_IDLE = tuple(1000 if ch == 3 else 1500 for ch in range(1, RC_INPUTS + 1))  # µs
_U16 = 0xFFFF
_HOME_MAX_M = 50_000.0  # ArduPilot's EKF_ORIGIN_MAX_DIST_M: DO_SET_HOME farther is refused


class Maintenance(_Vehicle):
    """Reboot, calibration, banner, home, RC; expects ``SimVehicle``'s state attributes."""

    def init_maintenance(self) -> None:
        self.boot_ms = 0  # the simulator's stamp at this vehicle's (re)boot
        self.reboot_pending = False
        self.rc_override: dict[int, int] = {}  # channel (1-based) -> µs
        self.rc_override_us = 0  # when the last override arrived

    # ------------------------------------------------------------------ reboot
    def _cmd_reboot(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        if p[0] != 1:
            return UNSUPPORTED
        if self.armed:
            return self.p.reboot_refuse
        self.reboot_pending = True
        return ACCEPTED

    def reboot_now(self) -> None:
        """The power cycle (at the tick after the acknowledged command): see the module
        docstring for what is reset and what is kept."""
        self.reboot_pending = False
        self.boot_ms = self.sim.stamp_ms
        x, y, _ = self.pose()
        self.launch_xy = (x, y)
        self.home_alt_m = self.origin[2]
        self.mode = self.p.boot_mode
        self.armed = self.in_air = self.takeoff_active = self.vel_ctrl = False
        self.alt_m = self.alt_target_m = self.climb_m_s = 0.0
        self.cmd, self.cmd_climb, self.flown, self.sp = (0.0, 0.0), 0.0, None, None
        self.last_sp_us, self.rc_override = None, {}
        now = self._now_us()
        for name, st in self.streams.items():
            for stream in list(st.interval):
                st.set(stream, 0, now)
            self.outbox[name].clear()
        self.init_guidance()
        self.init_fence()
        self.mission_restart()
        self.counters["reboots"] += 1
        for severity, text in self.p.banner:
            self.say_text(severity, text)

    # ------------------------------------------------------------------ calibration
    def _cmd_calibration(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        kind = _calibration_kind(p)
        if kind is None or kind not in self.p.calibration_texts:
            return UNSUPPORTED
        return self._calibrate(kind)

    def _cmd_mag_cal(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        if "mag_cal" not in self.p.calibration_texts:  # ArduPilot's own command
            return UNSUPPORTED
        return self._calibrate("mag_cal")

    def _calibrate(self, kind: str) -> int:
        if self.armed:
            self.say(M.MAV_SEVERITY_CRITICAL, "calibration_armed")
            return self.p.calibration_refuse
        for severity, text in self.p.calibration_texts[kind]:
            self.say_text(severity, text)
        self.counters[f"calibration_{kind}"] += 1
        return ACCEPTED

    # ------------------------------------------------------------------ banner, home
    def _cmd_banner(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        if not self.p.banner:
            return UNSUPPORTED
        for severity, text in self.p.banner:
            self.say_text(severity, text)
        return ACCEPTED

    def _cmd_set_home(self, p: CommandParams, link: str, extra: list[Message]) -> int:
        if p[0] == 1:
            x, y, _ = self.pose()
            alt = self.origin[2] + self.alt_m
        else:
            lat, lon, alt = p[4], p[5], p[6]
            if not all(math.isfinite(v) for v in (lat, lon, alt)) or not (
                -90 <= lat <= 90 and -180 <= lon <= 180
            ):
                return FAILED
            x, y = self.global_to_paper(lat, lon)
        if math.hypot(x, y) > _HOME_MAX_M:
            return FAILED
        self.launch_xy, self.home_alt_m = (x, y), float(alt)
        extra.append(self._message("HOME_POSITION"))
        return ACCEPTED

    # ------------------------------------------------------------------ RC
    def _on_rc_channels_override(self, m: Message, link: str) -> list[Message]:
        if m.get_srcSystem() != int(self.params.get("SYSID_MYGCS", 255)):
            self.counters["rc_override_foreign"] += 1
            return []
        for ch in range(1, RC_COUNT + 1):
            v = getattr(m, f"chan{ch}_raw")
            if ch <= 8:
                release, ignore = v == 0, v == _U16
            else:
                release, ignore = v == _U16 - 1, v in (0, _U16)
            if release:
                self.rc_override.pop(ch, None)
            elif not ignore and ch <= RC_INPUTS:
                self.rc_override[ch] = int(v)
        self.rc_override_us = self._now_us()
        return []

    def rc_values(self) -> list[int]:
        """The 18 channels' µs as RC_CHANNELS reports them now (overrides that timed out
        are dropped; RC_OVERRIDE_TIME < 0: they never time out)."""
        timeout = self.params.get("RC_OVERRIDE_TIME", 3.0)
        late = self._now_us() - self.rc_override_us > timeout * 1e6
        if self.rc_override and timeout >= 0 and late:
            self.rc_override = {}
        vals = [self.rc_override.get(ch, RC_IDLE[ch - 1]) for ch in range(1, RC_INPUTS + 1)]
        return vals + [0] * (RC_COUNT - RC_INPUTS)

    def _msg_rc_channels(self):
        return M.MAVLink_rc_channels_message(
            self.sim.stamp_ms - self.boot_ms, RC_INPUTS, *self.rc_values(), 255
        )


def _calibration_kind(p: CommandParams) -> str | None:
    """PREFLIGHT_CALIBRATION's one requested calibration (None: none, or several)."""
    asked = [
        kind
        for kind, on in (
            ("gyro", p[0] == 1),
            ("mag", p[1] == 1),
            ("baro", p[2] == 1),
            ("accel", p[4] == 1),
            ("level", p[4] == 2),
            ("accel_simple", p[4] == 4),
        )
        if on
    ]
    return asked[0] if len(asked) == 1 else None


MAINTENANCE_COMMANDS = {
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: Maintenance._cmd_reboot,
    M.MAV_CMD_PREFLIGHT_CALIBRATION: Maintenance._cmd_calibration,
    M.MAV_CMD_DO_START_MAG_CAL: Maintenance._cmd_mag_cal,
    M.MAV_CMD_DO_SEND_BANNER: Maintenance._cmd_banner,
    M.MAV_CMD_DO_SET_HOME: Maintenance._cmd_set_home,
}

MAINTENANCE_HANDLERS: dict[str, Handler] = {
    "RC_CHANNELS_OVERRIDE": Maintenance._on_rc_channels_override,
}
