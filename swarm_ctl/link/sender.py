"""The sender thread: HEARTBEAT at 1 Hz, PX4 keep-alive setpoints at 20 Hz during setup."""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

from swarm_ctl.link.common import (
    HEARTBEAT_PERIOD_S,
    KEEPALIVE_MIN_SENT,
    KEEPALIVE_PERIOD_S,
    TYPE_MASK_VEL_YAWRATE,
)
from swarm_ctl.mavlink_util import (
    M,
)

if TYPE_CHECKING:
    from swarm_ctl.link.parts import LinkParts as _Link
else:
    _Link = object


class SenderMixin(_Link):
    """The background sender of ``MavlinkVehicleLink`` (never on the control tick's path)."""

    def _start_sender(self) -> None:
        if self._sender is None:
            self._sender = threading.Thread(target=self._sender_loop, name="vlink-tx", daemon=True)
            self._sender.start()

    def _set_keepalive(self, on: bool) -> None:
        if on and not self._keepalive:
            self._keepalive_sent = 0
            self._keepalive_ready.clear()
        self._keepalive = on
        self._wake.set()

    def _sender_loop(self) -> None:
        next_hb = 0.0
        next_sp = 0.0
        while not self._stop.is_set():
            self._wake.clear()
            now = time.monotonic()
            try:
                if now >= next_hb:
                    self._send(
                        M.MAVLink_heartbeat_message(
                            M.MAV_TYPE_ONBOARD_CONTROLLER,
                            M.MAV_AUTOPILOT_INVALID,
                            0,
                            0,
                            M.MAV_STATE_ACTIVE,
                            3,
                        )
                    )
                    next_hb = now + HEARTBEAT_PERIOD_S
                if self._keepalive and self.autopilot is not None and now >= next_sp:
                    self._send_keepalive_setpoint()
                    next_sp = now + KEEPALIVE_PERIOD_S
            except OSError:
                self.stats["send_errors"] += 1
            wait = next_hb - now
            if self._keepalive:
                wait = min(wait, max(next_sp - now, 0.0))
            self._wake.wait(max(wait, 0.001))

    def _send_keepalive_setpoint(self) -> None:
        # time_boot_ms 0: a lock-step SITL never takes this for the answer to a tick
        assert self.autopilot is not None
        self._send(
            M.MAVLink_set_position_target_local_ned_message(
                0,
                self.autopilot.sysid,
                self._compid,
                M.MAV_FRAME_BODY_NED,
                TYPE_MASK_VEL_YAWRATE,
                *([0.0] * 11),
            )
        )
        self.stats["keepalive_setpoints"] += 1
        self._keepalive_sent += 1
        if self._keepalive_sent >= KEEPALIVE_MIN_SENT:
            self._keepalive_ready.set()
