"""Autopilot recipes: connect, take off, velocity control, hold and land (ArduPilot, PX4)."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, cast

from swarm_common.frames import w_to_yaw_rate
from swarm_ctl.link.common import (
    GROUND_OFFBOARD_CLIMB_M_S,
    KEEPALIVE_MIN_SENT,
    KEEPALIVE_PERIOD_S,
    TYPE_MASK_VEL_YAWRATE,
    AutopilotInfo,
    LinkError,
)
from swarm_ctl.link.wire import _SETPOINT
from swarm_ctl.mavlink_util import (
    M,
)

if TYPE_CHECKING:
    from swarm_ctl.link.parts import LinkParts as _Link
else:
    _Link = object


class RecipesMixin(_Link):
    """The ArduPilot / PX4 flows of ``MavlinkVehicleLink`` (see ``swarm_ctl.vehicle_link``)."""

    def connect(self, timeout_s: float = 10.0) -> AutopilotInfo:
        """Wait for an autopilot's HEARTBEAT (ignoring GCS, companion and other systems', and
        respecting ``target_system``), detect ArduPilot / PX4 from HEARTBEAT.autopilot."""
        self._start_sender()
        if not self._pump(timeout_s, lambda: self._sysid is not None):
            raise LinkError(
                f"no autopilot HEARTBEAT on {self.url!r} within {timeout_s:g} s"
                + (f" from sysid {self.target_system}" if self.target_system else "")
                + self._rx_hint()
            )
        assert self.autopilot is not None
        return self.autopilot

    def reconnect(self, timeout_s: float = 30.0) -> AutopilotInfo:
        """After the vehicle went silent (autopilot reboot, SITL restart): forget its telemetry
        and any keep-alive stream, then wait for a fresh HEARTBEAT from it."""
        self._set_keepalive(False)
        self._engaged_hb = None
        self._lpn = self._att = self._sample = None
        self._recent.clear()
        self._targets.clear()
        start = self._hb_count
        if not self._pump(timeout_s, lambda: self._hb_count > start):
            raise LinkError(
                f"vehicle on {self.url!r} did not come back within {timeout_s:g} s"
                + self._rx_hint()
            )
        self.stats["reconnects"] += 1
        assert self.autopilot is not None
        return self.autopilot

    def prepare(
        self, altitude_m: float, timeout_s: float = 60.0, *, px4_ground_offboard: bool = False
    ) -> None:
        """Take off to a hover ``altitude_m`` metres above home without velocity control (the
        vehicle stays put in the plane). ArduPilot ends in GUIDED, PX4 in AUTO.LOITER with a
        zero-velocity setpoint stream running (see the module docstring).

        ``px4_ground_offboard=True`` (PX4 only) is the ground-start order instead: stream
        setpoints, OFFBOARD, arm, then climb with stamped vz setpoints answering every sample
        (the lock-step SITL gates the vehicle from lift-off on). It ends hovering in OFFBOARD
        with the zero-velocity stream running; call ``begin_velocity_control`` soon, since a
        lock-step SITL waits up to its lockstep_timeout_s per tick until stamped setpoints come.
        """
        info = self._need_autopilot()
        if not altitude_m > 0:
            raise ValueError(f"altitude_m = {altitude_m!r}: expected > 0")
        deadline = time.monotonic() + timeout_s
        if self._already_hovering(altitude_m):
            # an agent restarted mid-flight (or a vehicle already in the air): no arming, no
            # takeoff (ArduCopter refuses NAV_TAKEOFF in flight); just the hover mode
            self.stats["resumed_in_air"] += 1
            if info.autopilot == "ardupilot":
                self.set_mode("GUIDED")
            else:
                self.set_mode("AUTO.LOITER")
                self._set_keepalive(True)
            return
        if info.autopilot == "ardupilot":
            if px4_ground_offboard:
                raise ValueError("px4_ground_offboard applies to PX4 autopilots only")
            self.set_mode("GUIDED")
            self.arm()
            self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m)
            self._wait_altitude(altitude_m, deadline, mode=None)
        elif px4_ground_offboard:
            self._ground_offboard_climb(altitude_m, deadline)
        else:
            self.set_param("MIS_TAKEOFF_ALT", altitude_m)
            self.arm()
            self.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
            self._wait_altitude(altitude_m, deadline, mode="AUTO.LOITER")
            self._set_keepalive(True)

    def _ground_offboard_climb(self, altitude_m: float, deadline: float) -> None:
        self._set_keepalive(True)
        if not self._keepalive_ready.wait(KEEPALIVE_PERIOD_S * KEEPALIVE_MIN_SENT * 4 + 1.0):
            raise LinkError("OFFBOARD: the setpoint keep-alive stream did not start")
        try:
            self.set_mode("OFFBOARD")
            self.arm()
        except LinkError:
            self._set_keepalive(False)
            raise
        self._set_keepalive(False)  # from here every sample is answered with a stamped setpoint
        after = None
        while True:
            s = self.next_sample(after, max(deadline - time.monotonic(), 0.0))
            if s is None:
                info = cast(AutopilotInfo, self.autopilot)  # connected (set_mode, arm above)
                raise LinkError(
                    f"OFFBOARD climb: sysid {info.sysid} did not reach {altitude_m:g} m"
                    f" in time (mode {info.mode})" + self._statustext_hint()
                )
            left_m = altitude_m - s.alt_m
            climb = GROUND_OFFBOARD_CLIMB_M_S
            if after is not None and s.time_boot_ms > after:  # arrive on the target, no overshoot
                climb = min(climb, left_m / ((s.time_boot_ms - after) / 1000.0))
            if left_m <= 1e-3:
                climb = 0.0
            self._send_setpoint(0.0, 0.0, s.time_boot_ms, climb)
            if climb == 0.0:
                break
            after = s.time_boot_ms
        self._set_keepalive(True)

    def begin_velocity_control(self) -> None:
        """Hand the vehicle to velocity setpoints. ArduPilot: nothing to do (GUIDED). PX4:
        with the setpoint stream running, DO_SET_MODE OFFBOARD (ack checked); then the stream
        stops and the caller's stamped setpoints take over (the lock-step SITL gates now)."""
        info = self._need_autopilot()
        if info.autopilot != "px4":
            self._engaged_hb = self._hb_count
            return
        if info.mode == "OFFBOARD":  # px4_ground_offboard: already there
            self._set_keepalive(False)
            self._engaged_hb = self._hb_count
            return
        if not self._keepalive:
            self._set_keepalive(True)
        if not self._keepalive_ready.wait(KEEPALIVE_PERIOD_S * KEEPALIVE_MIN_SENT * 4 + 1.0):
            raise LinkError("OFFBOARD: the setpoint keep-alive stream did not start")
        try:
            self.set_mode("OFFBOARD")
        finally:
            self._set_keepalive(False)
        self._engaged_hb = self._hb_count  # heartbeats from here on show the acked mode

    def control_lost(self) -> str | None:
        """Whether the vehicle has left velocity control since ``begin_velocity_control``: its
        mode ("AUTO.LOITER", "LAND", ... or "disarmed") if a HEARTBEAT received after it shows
        the vehicle out of OFFBOARD (PX4) / GUIDED (ArduPilot) or disarmed, else None (also
        before the first such heartbeat: the mode change was acknowledged). A failsafe (PX4
        offboard loss, battery, geofence) or an operator's mode switch does this; the vehicle
        then ignores our setpoints, and an agent that kept observing and learning would take
        the autopilot's hover for a disturbance."""
        info = self.autopilot
        engaged = self._engaged_hb
        if info is None or engaged is None or self._hb_count <= engaged:
            return None
        if not info.armed:
            return "disarmed"
        return None if info.mode == self.velocity_mode() else info.mode

    def velocity_mode(self) -> str:
        """The mode the agent flies in: "OFFBOARD" (PX4) or "GUIDED" (ArduPilot)."""
        return "OFFBOARD" if self._need_autopilot().autopilot == "px4" else "GUIDED"

    def hold(self) -> None:
        """Stop velocity control and hover: ArduPilot BRAKE (17), PX4 AUTO.LOITER (4, 3)."""
        info = self._need_autopilot()
        self._engaged_hb = None
        self._set_keepalive(False)
        self.set_mode("BRAKE" if info.autopilot == "ardupilot" else "AUTO.LOITER")

    def land(self, timeout_s: float | None = None) -> None:
        """NAV_LAND (ack checked); with ``timeout_s``, also wait until disarmed on the ground."""
        info = self._need_autopilot()
        self._set_keepalive(False)
        if info.autopilot == "px4":
            self.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        else:
            self.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0)
        if timeout_s is not None:
            self.wait_disarmed(timeout_s)

    def wait_disarmed(self, timeout_s: float) -> None:
        """Wait for a fresh HEARTBEAT that shows the vehicle disarmed."""
        self._need_autopilot()
        start = self._hb_count
        if not self._pump(
            timeout_s,
            lambda: (
                self._hb_count > start and self.autopilot is not None and not self.autopilot.armed
            ),
        ):
            raise LinkError(f"vehicle sysid {self._sysid} still armed after {timeout_s:g} s")

    def _already_hovering(self, altitude_m: float, wait_s: float = 2.0) -> bool:
        """True if the vehicle is armed and at the altitude (waits briefly for a sample)."""
        self._pump(wait_s, lambda: self._sample is not None and self.autopilot is not None)
        s, info = self._sample, self.autopilot
        if s is None or info is None or not info.armed:
            return False
        return s.alt_m >= altitude_m - self.alt_tol_m

    def _wait_altitude(self, altitude_m: float, deadline: float, mode: str | None) -> None:
        info = self._need_autopilot()
        # Only state reported after the takeoff command counts: a HEARTBEAT or
        # EXTENDED_SYS_STATE stored before it (disarmed, on the ground) says nothing about the
        # climb, and an altitude sample can arrive before the first armed heartbeat does.
        hb_start, esys_start = self._hb_count, self._esys_count
        esys_streamed = esys_start > 0

        def reached() -> bool:
            s = self._sample
            if s is None or s.alt_m < altitude_m - self.alt_tol_m:
                return False
            ap = cast(AutopilotInfo, self.autopilot)  # connected (_need_autopilot above)
            if self._hb_count <= hb_start or not ap.armed:
                return False
            if esys_streamed and (
                self._esys_count <= esys_start or self._landed_state == M.MAV_LANDED_STATE_TAKEOFF
            ):
                return False
            return mode is None or ap.mode == mode

        if not self._pump(deadline - time.monotonic(), reached):
            s = self._sample
            alt = f"{s.alt_m:.2f} m" if s is not None else "unknown (no LOCAL_POSITION_NED)"
            raise LinkError(
                f"MAV_CMD_NAV_TAKEOFF: sysid {info.sysid} did not reach {altitude_m:g} m"
                + (f" in {mode}" if mode else "")
                + f" in time (altitude {alt}, mode {cast(AutopilotInfo, self.autopilot).mode})"
                + self._statustext_hint()
            )

    def send_velocity(
        self, v_m_s: float, w_rad_s: float, time_boot_ms: int, v_left_m_s: float = 0.0
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED, velocity + yaw rate (1479):
        vx = v (forward, m/s), vy = −v_left (right, m/s: a multicopter's lateral command,
        0 for the paper's unicycle), vz = 0, yaw_rate = −w (rad/s, cw); stamped with the
        ``time_boot_ms`` of the sample this answers (float32 on the wire)."""
        if not (math.isfinite(v_m_s) and math.isfinite(w_rad_s) and math.isfinite(v_left_m_s)):
            raise ValueError(
                f"non-finite velocity command v={v_m_s!r} w={w_rad_s!r} v_left={v_left_m_s!r}"
            )
        self._send_setpoint(v_m_s, w_rad_s, time_boot_ms, 0.0, -v_left_m_s)
        self.stats["setpoints"] += 1

    def _send_setpoint(
        self, v_m_s: float, w_rad_s: float, stamp_ms: int, climb_m_s: float, right_m_s=0.0
    ):
        # SET_POSITION_TARGET_LOCAL_NED, in pymavlink's field order (mavfast encodes it)
        self._send_fast(
            _SETPOINT,
            (
                int(stamp_ms) & 0xFFFFFFFF,
                self._need_autopilot().sysid,
                self._compid,
                M.MAV_FRAME_BODY_NED,
                TYPE_MASK_VEL_YAWRATE,
                0.0,
                0.0,
                0.0,
                v_m_s,
                right_m_s,
                -climb_m_s,
                0.0,
                0.0,
                0.0,
                0.0,
                w_to_yaw_rate(w_rad_s),
            ),
        )
