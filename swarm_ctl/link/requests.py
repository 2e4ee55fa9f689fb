"""Requests: COMMAND_LONG with ack matching and retries, PARAM_SET, modes, arming."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from swarm_ctl.link.common import (
    AUX_STREAMS_HZ,
    IN_PROGRESS_TIMEOUT_S,
    AutopilotInfo,
    LinkError,
)
from swarm_ctl.mavlink_util import (
    ARDUCOPTER_MODES,
    PX4_MODES,
    M,
    command_name,
    float32,
    result_name,
)

if TYPE_CHECKING:
    from swarm_ctl.link.parts import LinkParts as _Link
else:
    _Link = object


class RequestsMixin(_Link):
    """Commands with acks and retries of ``MavlinkVehicleLink`` (``vehicle_gone``,
    ``silent_for_s`` and ``silence_timeout_s`` come from the wire part)."""

    def _need_autopilot(self) -> AutopilotInfo:
        if self._closed:
            raise LinkError("the vehicle link is closed")
        if self.autopilot is None:
            raise LinkError("not connected: call connect() first")
        return self.autopilot

    def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG to the vehicle; returns the result (ACCEPTED) or raises ``LinkError``.

        Waits for the COMMAND_ACK of this command from the vehicle's sysid/compid addressed
        to us; re-sends with confirmation + 1 after ``ack_timeout_s`` (``retries`` times); an
        IN_PROGRESS ack keeps waiting (up to 10 s after the latest one) without re-sending.
        A vehicle silent for ``silence_timeout_s`` gets no re-send: it is gone, and a dead
        link must not hold its caller for the whole retry budget (a large fleet's setup
        raises ``retries`` to 16).
        """
        sysid = self._need_autopilot().sysid
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        name = command_name(command)
        self._acks.pop(command, None)
        for confirmation in range(self.retries + 1):
            if confirmation:
                self._give_up_if_gone(f"{name}: no COMMAND_ACK from sysid {sysid}", confirmation)
                self.stats["retries"] += 1
            self._send(
                M.MAVLink_command_long_message(sysid, self._compid, command, confirmation, *p)
            )
            self.stats["commands"] += 1
            deadline = time.monotonic() + self.ack_timeout_s
            while self._pump(deadline - time.monotonic(), lambda: command in self._acks):
                ack = self._acks.pop(command)
                if ack.result == M.MAV_RESULT_IN_PROGRESS:
                    deadline = time.monotonic() + IN_PROGRESS_TIMEOUT_S
                    continue
                if ack.result == M.MAV_RESULT_ACCEPTED:
                    return ack.result
                raise LinkError(
                    f"{name} refused by sysid {sysid}: {result_name(ack.result)}"
                    + self._statustext_hint()
                )
        raise LinkError(
            f"{name}: no COMMAND_ACK from sysid {sysid} after {self.retries + 1} attempts "
            f"of {self.ack_timeout_s:g} s" + self._rx_hint()
        )

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET of a REAL32 parameter, confirmed by a PARAM_VALUE echo of float32(value)."""
        sysid = self._need_autopilot().sysid
        want = float32(value)
        for attempt in range(self.retries + 1):
            if attempt:
                self._give_up_if_gone(f"PARAM_SET {name}: no PARAM_VALUE echo from sysid {sysid}",
                                      attempt)  # fmt: skip
                self.stats["retries"] += 1
            seq = self._param_seq
            self._send(
                M.MAVLink_param_set_message(
                    sysid, self._compid, name.encode(), want, M.MAV_PARAM_TYPE_REAL32
                )
            )
            echoed = lambda seq=seq: self._params.get(name, (-1, 0.0))[0] > seq  # noqa: E731
            if self._pump(self.ack_timeout_s, echoed):
                got = self._params[name][1]
                if got == want:
                    return
                raise LinkError(
                    f"PARAM_SET {name} = {want:g} refused by sysid {sysid}: it reports {got:g}"
                    + self._statustext_hint()
                )
        raise LinkError(
            f"PARAM_SET {name}: no PARAM_VALUE echo from sysid {sysid} after "
            f"{self.retries + 1} attempts of {self.ack_timeout_s:g} s" + self._rx_hint()
        )

    def _give_up_if_gone(self, what: str, attempts: int) -> None:
        """Raise ``LinkError`` instead of a re-send if the vehicle is gone (``vehicle_gone``)."""
        if self.vehicle_gone():
            self.stats["gave_up_silent"] += 1
            raise LinkError(
                f"{what} after {attempts} attempt{'s' if attempts > 1 else ''}; not re-sent: "
                f"the vehicle has been silent for {self.silent_for_s():.1f} s (silence "
                f"timeout {self.silence_timeout_s:g} s)"
            )

    def set_mode(self, mode: str) -> None:
        """DO_SET_MODE by name (ArduCopter: "GUIDED", "BRAKE", ...; PX4: "OFFBOARD", ...).
        param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (| SAFETY_ARMED once armed); unused params
        NaN on PX4, 0 on ArduPilot (as MAVSDK)."""
        info = self._need_autopilot()
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if info.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if info.autopilot == "px4":
            if mode not in PX4_MODES:
                raise ValueError(f"PX4 mode {mode!r}: expected one of {', '.join(PX4_MODES)}")
            main, sub = PX4_MODES[mode]
            nan = math.nan
            self.command(M.MAV_CMD_DO_SET_MODE, base, main, sub, nan, nan, nan, nan)
        else:
            if mode not in ARDUCOPTER_MODES:
                raise ValueError(f"ArduCopter mode {mode!r}: one of {', '.join(ARDUCOPTER_MODES)}")
            self.command(M.MAV_CMD_DO_SET_MODE, base, ARDUCOPTER_MODES[mode])

    def arm(self) -> None:
        """COMPONENT_ARM_DISARM param1 = 1 (no force)."""
        self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def request_streams(self, rate_hz: float, *, aux: bool = True, targets: bool = False) -> None:
        """SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED and ATTITUDE at ``rate_hz`` (acks checked,
        a refusal raises); with ``targets`` POSITION_TARGET_LOCAL_NED at the same rate (the
        setpoint in force, for ``flown_commands``; best effort, a refusal is counted as
        ``target_stream_refused``); with ``aux`` HEARTBEAT and EXTENDED_SYS_STATE at a few Hz
        (best effort)."""
        if not rate_hz > 0:
            raise ValueError(f"rate_hz = {rate_hz!r}: expected > 0")
        interval_us = round(1e6 / rate_hz)
        for name in ("LOCAL_POSITION_NED", "ATTITUDE"):
            msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
        if targets:
            try:
                self.command(
                    M.MAV_CMD_SET_MESSAGE_INTERVAL,
                    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                    interval_us,
                )
            except LinkError:
                self.stats["target_stream_refused"] += 1
        for name, hz in AUX_STREAMS_HZ.items() if aux else ():
            msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
            try:
                self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, round(1e6 / hz))
            except LinkError:
                self.stats["aux_stream_refused"] += 1
