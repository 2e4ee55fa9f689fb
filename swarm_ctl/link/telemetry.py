"""Telemetry state: every received message dispatched into the link's state; samples."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import TYPE_CHECKING, cast

from swarm_common.frames import ned_to_paper
from swarm_ctl.link.common import (
    _AUTOPILOTS,
    _NOT_AUTOPILOT_TYPES,
    AutopilotInfo,
    VehicleSample,
)
from swarm_ctl.mavlink_util import (
    M,
    result_name,
)

if TYPE_CHECKING:
    from swarm_ctl.link.parts import LinkParts as _Link
else:
    _Link = object

# the message types ``_dispatch`` reads: the receive path skips every other type unread
# (mavfast.skip_all_but), e.g. the autopilot's default streams SYS_STATUS, GPS_RAW_INT,
# VFR_HUD, ... which come in bursts (all due at the same tick every 0.5 s)
DISPATCHED = frozenset({"LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED",
                        "COMMAND_ACK", "HEARTBEAT", "PARAM_VALUE", "EXTENDED_SYS_STATE",
                        "STATUSTEXT"})  # fmt: skip
# a STATUSTEXT announcing a geofence breach, lower case: ArduCopter "<fences> breached"
# (AC_Fence::print_fence_message: "Circle fence breached", "Max Alt and Circle fences
# breached"), PX4 "Geofence: exceeding ..." / "Geofence: approaching or outside geofence"
# (commander geofenceCheck.cpp); docs/sitl.md, "Geofence". SYS_STATUS's geofence bit is not
# read: SYS_STATUS stays skipped unread (a decoded one would send the rest of its datagram
# through pymavlink), so a breach whose text is lost shows only as the mode change
FENCE_BREACH_TEXTS = ("fence breached", "fences breached", "geofence: ")


class TelemetryMixin(_Link):
    """Received-message dispatch and sample pairing of ``MavlinkVehicleLink``."""

    def next_sample(self, after_ms: int | None, timeout_s: float) -> VehicleSample | None:
        """Lock-step: the newest complete sample (LOCAL_POSITION_NED + ATTITUDE of one stamp)
        with time_boot_ms > ``after_ms`` (any, if None); blocks up to ``timeout_s``, else None."""

        def ready() -> bool:
            s = self._sample
            return s is not None and (after_ms is None or s.time_boot_ms > after_ms)

        return self._sample if self._pump(timeout_s, ready) else None

    def latest_sample(self) -> VehicleSample | None:
        """Real time: read what is queued, return the newest complete sample (or None)."""
        self._pump(0.0, lambda: False)
        return self._sample

    def flown_commands(
        self, after_ms: int, sample: VehicleSample
    ) -> list[tuple[VehicleSample, tuple[float, float] | None]]:
        """Every remembered sample stamped after ``after_ms`` up to ``sample`` (the ones an
        agent skipped, then ``sample``), oldest first, each with the velocity setpoint the
        autopilot reported in force over the step that ended at it: (v m/s forward, w rad/s
        ccw) from the newest POSITION_TARGET_LOCAL_NED stamped after the sample before and
        no later than this one (ArduPilot and PX4 report MAV_FRAME_LOCAL_NED; BODY_NED is
        taken too); None where none was reported or it holds no velocity and yaw rate."""
        t_end = sample.time_boot_ms
        samples = []
        for s in reversed(self._recent):  # newest first: a tick's worth is a few at most
            t = s.time_boot_ms
            if t <= after_ms:
                break
            if t <= t_end:
                samples.append(s)
        samples.reverse()
        if not samples or samples[-1].time_boot_ms != t_end:
            samples.append(sample)
        out = []
        prev_ms = after_ms
        targets = self._targets
        for s in samples:
            found = None
            for tgt in reversed(targets):
                if prev_ms < tgt[0] <= s.time_boot_ms:
                    found = tgt
                    break
            out.append((s, None if found is None else _target_command(found, s.theta_rad)))
            prev_ms = s.time_boot_ms
        return out

    def _dispatch(self, m, now: float) -> None:
        stats = self.stats
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            stats["bad_data"] += 1
            if "signature" in str(getattr(m, "reason", "")).lower():
                stats["bad_signature"] += 1
            return
        if isinstance(m, M.MAVLink_unknown):  # a message id the dialect lacks
            stats["unknown_id"] += 1
            return
        src = m.get_srcSystem()
        if self._sysid is None:
            if mtype == "HEARTBEAT":
                self._consider_heartbeat(m)
                if self._sysid is not None:
                    self._heard_s = now
            else:
                stats["ignored_before_connect"] += 1
            return
        if src != self._sysid:
            stats["wrong_system"] += 1
            return
        if m.get_srcComponent() != self._compid:
            stats["other_component"] += 1
            return
        self._heard_s = now  # the vehicle is talking (see silence_timeout_s)
        if mtype == "LOCAL_POSITION_NED":
            if not (math.isfinite(m.x) and math.isfinite(m.y) and math.isfinite(m.z)):
                stats["nonfinite_telemetry"] += 1
                return
            self._lpn = m
            self._pair(now)
        elif mtype == "ATTITUDE":
            if not math.isfinite(m.yaw):
                stats["nonfinite_telemetry"] += 1
                return
            self._att = m
            self._pair(now)
        elif mtype == "POSITION_TARGET_LOCAL_NED":
            if not (math.isfinite(m.vx) and math.isfinite(m.vy) and math.isfinite(m.yaw_rate)):
                stats["nonfinite_telemetry"] += 1
                return
            self._targets.append(
                (m.time_boot_ms, m.coordinate_frame, m.type_mask, m.vx, m.vy, m.yaw_rate)
            )
            stats["targets"] += 1
        elif mtype == "COMMAND_ACK":
            if m.target_system not in (0, self.source_system) or m.target_component not in (
                0,
                self.source_component,
            ):
                stats["ack_not_for_us"] += 1
                return
            stats[f"ack_{result_name(m.result)}"] += 1
            self._acks[m.command] = m
        elif mtype == "HEARTBEAT":
            self._hb_count += 1
            armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            # connected (_sysid set): there is an autopilot
            self.autopilot = replace(
                cast(AutopilotInfo, self.autopilot), custom_mode=m.custom_mode, armed=armed
            )
        elif mtype == "PARAM_VALUE":
            self._param_seq += 1
            self._params[m.param_id] = (self._param_seq, m.param_value)
        elif mtype == "EXTENDED_SYS_STATE":
            self._esys_count += 1
            self._landed_state = m.landed_state
        elif mtype == "STATUSTEXT":
            self.statustexts.append((m.severity, m.text))
            low = m.text.lower()
            if any(t in low for t in FENCE_BREACH_TEXTS):
                self.fence_texts.append((m.text, self._sample))
                stats["fence_breach_texts"] += 1

    def geofence_breaches(self) -> list[tuple[str, VehicleSample | None]]:
        """The geofence breaches announced since the last call (the autopilot's STATUSTEXT,
        the newest sample when it came), oldest first."""
        out = list(self.fence_texts)
        self.fence_texts.clear()
        return out

    def _consider_heartbeat(self, m) -> None:
        src = m.get_srcSystem()
        if m.type in _NOT_AUTOPILOT_TYPES or m.autopilot == M.MAV_AUTOPILOT_INVALID:
            self.stats["ignored_heartbeats"] += 1
            return
        if (self.target_system is not None and src != self.target_system) or (
            src == self.source_system
        ):
            self.stats["wrong_system"] += 1
            return
        kind = _AUTOPILOTS.get(m.autopilot)
        if kind is None:
            self.stats["unsupported_autopilot"] += 1
            return
        self._sysid = src
        self._compid = m.get_srcComponent()
        self._hb_count = 1
        if self._udpin and self._rx_addr is not None:
            self.peer_address = self._rx_addr
            with self._tx_lock:
                self._conn.clients = {self._rx_addr}
                self._conn.clients_last_alive = {self._rx_addr: time.time()}
        self.autopilot = AutopilotInfo(
            autopilot=kind,
            sysid=src,
            compid=self._compid,
            custom_mode=m.custom_mode,
            armed=bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED),
        )

    def _pair(self, now: float) -> None:
        lpn, att = self._lpn, self._att
        if lpn is None or att is None:
            return
        t = lpn.time_boot_ms
        if abs(t - att.time_boot_ms) > self.pair_tolerance_ms:
            return
        last = self._sample
        if last is not None and t <= last.time_boot_ms:
            if t >= last.time_boot_ms - 2_000:
                return  # already have it (or older: UDP may reorder, never by seconds)
            self.stats["time_reset"] += 1  # the autopilot rebooted: its clock went back
        x, y, theta = ned_to_paper(lpn.x, lpn.y, att.yaw)
        self._sample = VehicleSample(t, x, y, theta, -lpn.z, now)
        self._recent.append(self._sample)
        self.stats["samples"] += 1

    def _statustext_hint(self) -> str:
        if not self.statustexts:
            return ""
        return f" (autopilot said: {self.statustexts[-1][1]!r})"


_VEL_IGNORED = 8 | 16 | 32  # POSITION_TARGET_TYPEMASK: vx, vy, vz ignored
_YAW_RATE_IGNORED = 2048


def _target_command(target: tuple, theta_rad: float) -> tuple[float, float] | None:
    """(v m/s forward, w rad/s ccw) of a reported setpoint (time_boot_ms, frame, type_mask,
    vx, vy, yaw_rate) at heading ``theta_rad`` (paper frame: NED north/east velocity
    projected on the heading, whose NED yaw is π/2 − θ); None if it is not a velocity and
    yaw-rate setpoint in a frame we know."""
    _, frame, mask, vx, vy, yaw_rate = target
    if mask & _VEL_IGNORED or mask & _YAW_RATE_IGNORED:
        return None
    if frame == M.MAV_FRAME_LOCAL_NED:
        v = vx * math.sin(theta_rad) + vy * math.cos(theta_rad)
    elif frame == M.MAV_FRAME_BODY_NED:
        v = vx
    else:
        return None
    return (v, -yaw_rate)
