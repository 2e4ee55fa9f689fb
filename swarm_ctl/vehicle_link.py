"""The agent's vehicle link: one pymavlink client flying one ArduPilot or PX4 vehicle.

The link speaks MAVLink 2 (dialect ``ardupilotmega``, see ``swarm_ctl.mavlink_util``) over
any connection string pymavlink's ``mavutil`` takes (``udpin:127.0.0.1:14540``,
``udpout:10.0.0.2:14550``, ``tcp:127.0.0.1:5760``, serial ``/dev/ttyACM0,57600``). It never
imports ``sitl_sim``: it flies a real autopilot exactly as it flies the bundled SITL.

Recipes (``prepare`` then ``begin_velocity_control``):

- ArduPilot (ArduCopter): DO_SET_MODE GUIDED (1, 4) → arm → NAV_TAKEOFF (param7 = altitude,
  metres above home) → wait until LOCAL_POSITION_NED altitude is within ``alt_tol_m``, a
  HEARTBEAT received after the command shows the vehicle armed, and EXTENDED_SYS_STATE (if
  streamed) received after it no longer says TAKEOFF. No setpoint is sent during the
  climb: ArduCopter ends a GUIDED takeoff on the first velocity setpoint. Velocity control
  needs no mode change: GUIDED accepts velocity + yaw-rate setpoints.
- PX4: PARAM_SET MIS_TAKEOFF_ALT (confirmed by the PARAM_VALUE echo of the exact float32) →
  arm → NAV_TAKEOFF with NaN params (as MAVSDK) → wait for AUTO.LOITER at altitude → a
  background thread streams zero-velocity setpoints at 20 Hz (PX4 refuses OFFBOARD without a
  setpoint stream). ``begin_velocity_control`` then asks for OFFBOARD (DO_SET_MODE 129, 6)
  while that stream still runs, and stops the stream once the mode is acknowledged.

Every COMMAND_LONG waits for the COMMAND_ACK matched on command and on the vehicle's system
and component, and addressed to us; it is re-sent (``confirmation`` + 1) on timeout, and a
refusal raises ``LinkError``. All reading goes through one receive path (``_pump``) that
dispatches every message it reads, so telemetry that arrives while an ack is awaited is kept.

Hostile input: every frame that is not used is counted in ``stats`` (``bad_data``,
``bad_signature``, ``truncated``, ``unknown_id``, ``wrong_system``, ``other_component``,
``ack_not_for_us``, ``nonfinite_telemetry``, ``ignored_before_connect``). A udpin link accepts
datagrams from any sender: before ``connect`` identifies the autopilot every sender also
receives our frames (pymavlink's rule); afterwards only the autopilot's address does
(``peer_address``) and datagrams from elsewhere are counted as ``foreign_datagrams``. Without
signing, anyone who can reach the port can still forge the vehicle's sysid; with a signing key
on both sides forged frames are dropped as ``bad_signature``/``bad_data``.

Frames: samples are in the paper's frame (x east, y north, θ ccw from east), converted by
``swarm_common.frames`` only; setpoints are MAV_FRAME_BODY_NED (vx forward = v, yaw rate = −w).
"""

from __future__ import annotations

import collections
import contextlib
import math
import select
import threading
import time
from dataclasses import dataclass, replace

from swarm_common.frames import ned_to_paper, w_to_yaw_rate
from swarm_common.keys import harden_signing
from swarm_ctl.mavlink_util import (
    ARDUCOPTER_MODES,
    PX4_MODES,
    M,
    command_name,
    float32,
    mode_name,
    result_name,
    signing_timestamp_now,
    split_serial_url,
)

__all__ = [
    "TYPE_MASK_VEL_YAWRATE",
    "AutopilotInfo",
    "LinkError",
    "MavlinkVehicleLink",
    "VehicleSample",
    "agent_source_system",
]

TYPE_MASK_VEL_YAWRATE = 0x05C7  # 1479: ignore position, acceleration and yaw; use vel + yaw rate
DEFAULT_SOURCE_SYSTEM = 245  # MAVSDK's default GCS sysid; agents should use agent_source_system
MAV_COMP_ID_ONBOARD_COMPUTER = 191
HEARTBEAT_PERIOD_S = 1.0
KEEPALIVE_PERIOD_S = 0.05  # 20 Hz, as MAVSDK's offboard plugin resends setpoints
KEEPALIVE_MIN_SENT = 10  # setpoints streamed (0.5 s at 20 Hz) before OFFBOARD is requested
GROUND_OFFBOARD_CLIMB_M_S = 1.0  # px4_ground_offboard climb rate
IN_PROGRESS_TIMEOUT_S = 10.0  # how long an IN_PROGRESS ack keeps us waiting for the final one
AUX_STREAMS_HZ = {"HEARTBEAT": 4.0, "EXTENDED_SYS_STATE": 4.0}  # best effort
_NOT_AUTOPILOT_TYPES = frozenset(
    {
        M.MAV_TYPE_GCS,
        M.MAV_TYPE_ONBOARD_CONTROLLER,
        M.MAV_TYPE_GIMBAL,
        M.MAV_TYPE_ADSB,
        M.MAV_TYPE_CAMERA,
        M.MAV_TYPE_ANTENNA_TRACKER,
    }
)
_AUTOPILOTS = {M.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", M.MAV_AUTOPILOT_PX4: "px4"}
_MAX_READS_PER_DRAIN = 2000


class LinkError(RuntimeError):
    """A vehicle-link operation failed; the message names the command and result/timeout."""


@dataclass(frozen=True)
class AutopilotInfo:
    """The connected autopilot, as its latest HEARTBEAT shows it."""

    autopilot: str  # "ardupilot" | "px4"
    sysid: int
    compid: int
    custom_mode: int
    armed: bool

    @property
    def mode(self) -> str:
        """Mode name ("GUIDED", "AUTO.LOITER", ...) or the custom_mode number as text."""
        return mode_name(self.autopilot, self.custom_mode)


@dataclass(frozen=True)
class VehicleSample:
    """One control-rate state of the vehicle, in the PAPER frame.

    time_boot_ms: the autopilot's LOCAL_POSITION_NED stamp (== ATTITUDE's in lock-step);
    x_m east, y_m north, theta_rad ccw from east (wrapped to (−π, π]) via
    ``frames.ned_to_paper(LOCAL_POSITION_NED.x, .y, ATTITUDE.yaw)``; alt_m = −z (m up);
    received_s: ``time.monotonic()`` when the completing message was read.
    """

    time_boot_ms: int
    x_m: float
    y_m: float
    theta_rad: float
    alt_m: float
    received_s: float


def agent_source_system(agent_id: int) -> int:
    """A distinct MAVLink source system for agent ``agent_id`` (0-based): 245 − agent_id.

    Below MAVSDK's/QGroundControl's 245/255 and above the vehicles' own ids (1..N) for N up to
    ~120; pass it as ``MavlinkVehicleLink(source_system=...)``.
    """
    sysid = DEFAULT_SOURCE_SYSTEM - agent_id
    if not 1 <= sysid <= 255 or agent_id < 0:
        raise ValueError(f"agent_id = {agent_id!r}: expected 0..{DEFAULT_SOURCE_SYSTEM - 1}")
    return sysid


class MavlinkVehicleLink:
    """A MAVLink client for one vehicle (see the module docstring for the recipes).

    url: a mavutil connection string. target_system: the vehicle's sysid (None = the first
    autopilot heard). source_system / source_component: our own ids (give every agent its
    own source_system, e.g. ``agent_source_system(i)``). signing_key: 32-byte MAVLink 2
    signing key (outgoing frames signed with ``signing_link_id``; unsigned or wrongly signed
    incoming frames are dropped and counted). ack_timeout_s / retries: per attempt and number
    of re-sends of a command. pair_tolerance_ms: how far apart the LOCAL_POSITION_NED and
    ATTITUDE stamps of one sample may be (0 = identical, as the lock-step SITL sends them;
    a real autopilot stamps them separately, use ~20). alt_tol_m: altitude reached when within
    this of the target.
    """

    def __init__(
        self,
        url: str,
        *,
        target_system: int | None = None,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        ack_timeout_s: float = 1.0,
        retries: int = 3,
        pair_tolerance_ms: int = 0,
        alt_tol_m: float = 0.3,
        baud: int = 57600,
    ) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("signing_key must be 32 bytes")
        if not 1 <= source_system <= 255:
            raise ValueError(f"source_system = {source_system!r}: expected 1..255")
        self.url = url
        self.target_system = target_system
        self.source_system = source_system
        self.source_component = source_component
        self.ack_timeout_s = float(ack_timeout_s)
        self.retries = int(retries)
        self.pair_tolerance_ms = int(pair_tolerance_ms)
        self.alt_tol_m = float(alt_tol_m)
        self.stats: collections.Counter = collections.Counter()
        self.autopilot: AutopilotInfo | None = None
        self.statustexts: collections.deque[tuple[int, str]] = collections.deque(maxlen=8)

        from pymavlink import mavutil  # lazy: mavutil's import sets MAVLINK_DIALECT in environ

        device, baud = split_serial_url(url, baud)
        try:
            self._conn = mavutil.mavlink_connection(
                device, baud=baud, source_system=source_system, source_component=source_component
            )
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open {url!r}: {exc}") from exc
        # Our own MAVLink 2 codecs (never mavutil's environment-selected one): one to send
        # (shared by two threads under a lock), one to parse (receive path only).
        self._tx = M.MAVLink(self._conn, srcSystem=source_system, srcComponent=source_component)
        self._rx = M.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._rx.robust_parsing = True
        self._conn.mav = self._tx  # mavutil's recv_msg (unused) would otherwise switch codecs
        self._conn.first_byte = False
        self._conn.WIRE_PROTOCOL_VERSION = "2.0"
        self._signing = signing_key is not None
        if signing_key is not None:
            ts = signing_timestamp_now()
            for codec in (self._tx, self._rx):
                codec.signing.secret_key = signing_key
                codec.signing.timestamp = ts
                codec.signing.allow_unsigned_callback = None
            self._tx.signing.sign_outgoing = True
            self._tx.signing.link_id = signing_link_id & 0xFF
            harden_signing(self._rx)  # pymavlink lets a forged timestamp lock out the vehicle
        self._fd = self._fileno()
        # UDP: a frame never spans datagrams, so a truncated tail is dropped, not carried over
        self._datagrams = isinstance(self._conn, mavutil.mavudp)
        # udpin: pymavlink sends every frame to *every* address it ever received a datagram
        # from; we read the datagrams ourselves and, once the autopilot is identified, send
        # only to the address its HEARTBEAT came from (see _recv_udpin).
        self._udpin = self._datagrams and bool(getattr(self._conn, "udp_server", False))
        self._rx_addr: tuple | None = None
        self.peer_address: tuple | None = None
        self._tx_lock = threading.Lock()
        self._closed = False
        # state fed by the receive path
        self._sysid: int | None = None
        self._compid = 1
        self._hb_count = 0
        self._acks: dict[int, object] = {}
        self._params: dict[str, tuple[int, float]] = {}
        self._param_seq = 0
        self._landed_state: int | None = None
        self._esys_count = 0
        self._lpn = None
        self._att = None
        self._sample: VehicleSample | None = None
        # sender thread (heartbeat, PX4 keep-alive setpoints)
        self._sender: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._keepalive = False
        self._keepalive_sent = 0
        self._keepalive_ready = threading.Event()

    # ------------------------------------------------------------------ lifecycle
    @property
    def local_address(self) -> tuple[str, int] | None:
        """The (host, port) our UDP/TCP socket is bound to, if it is a socket."""
        port = getattr(self._conn, "port", None)
        try:
            return port.getsockname()[:2]
        except (AttributeError, OSError):
            return None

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
        self._lpn = self._att = self._sample = None
        start = self._hb_count
        if not self._pump(timeout_s, lambda: self._hb_count > start):
            raise LinkError(
                f"vehicle on {self.url!r} did not come back within {timeout_s:g} s"
                + self._rx_hint()
            )
        self.stats["reconnects"] += 1
        assert self.autopilot is not None
        return self.autopilot

    def close(self) -> None:
        """Stop the sender thread and close the connection (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        if self._sender is not None and self._sender is not threading.current_thread():
            self._sender.join(2.0)
        with contextlib.suppress(OSError):
            self._conn.close()

    def __enter__(self) -> MavlinkVehicleLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ setup
    def request_streams(self, rate_hz: float) -> None:
        """SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED and ATTITUDE at ``rate_hz`` (acks checked,
        a refusal raises), HEARTBEAT and EXTENDED_SYS_STATE at a few Hz (best effort)."""
        if not rate_hz > 0:
            raise ValueError(f"rate_hz = {rate_hz!r}: expected > 0")
        interval_us = round(1e6 / rate_hz)
        for name in ("LOCAL_POSITION_NED", "ATTITUDE"):
            msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
        for name, hz in AUX_STREAMS_HZ.items():
            msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
            try:
                self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, round(1e6 / hz))
            except LinkError:
                self.stats["aux_stream_refused"] += 1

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
                raise LinkError(
                    f"OFFBOARD climb: sysid {self.autopilot.sysid} did not reach {altitude_m:g} m"
                    f" in time (mode {self.autopilot.mode})" + self._statustext_hint()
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
            return
        if info.mode == "OFFBOARD":  # px4_ground_offboard: already there
            self._set_keepalive(False)
            return
        if not self._keepalive:
            self._set_keepalive(True)
        if not self._keepalive_ready.wait(KEEPALIVE_PERIOD_S * KEEPALIVE_MIN_SENT * 4 + 1.0):
            raise LinkError("OFFBOARD: the setpoint keep-alive stream did not start")
        try:
            self.set_mode("OFFBOARD")
        finally:
            self._set_keepalive(False)

    # ------------------------------------------------------------------ control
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

    def send_velocity(self, v_m_s: float, w_rad_s: float, time_boot_ms: int) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED, velocity + yaw rate (1479):
        vx = v (forward, m/s), vy = vz = 0, yaw_rate = −w (rad/s, cw); stamped with the
        ``time_boot_ms`` of the sample this answers (float32 on the wire)."""
        if not (math.isfinite(v_m_s) and math.isfinite(w_rad_s)):
            raise ValueError(f"non-finite velocity command v={v_m_s!r} w={w_rad_s!r}")
        self._send_setpoint(v_m_s, w_rad_s, time_boot_ms, 0.0)
        self.stats["setpoints"] += 1

    def _send_setpoint(self, v_m_s: float, w_rad_s: float, stamp_ms: int, climb_m_s: float):
        self._send(
            M.MAVLink_set_position_target_local_ned_message(
                int(stamp_ms) & 0xFFFFFFFF,
                self._need_autopilot().sysid,
                self._compid,
                M.MAV_FRAME_BODY_NED,
                TYPE_MASK_VEL_YAWRATE,
                0.0,
                0.0,
                0.0,
                v_m_s,
                0.0,
                -climb_m_s,
                0.0,
                0.0,
                0.0,
                0.0,
                w_to_yaw_rate(w_rad_s),
            )
        )

    def hold(self) -> None:
        """Stop velocity control and hover: ArduPilot BRAKE (17), PX4 AUTO.LOITER (4, 3)."""
        info = self._need_autopilot()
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

    # ------------------------------------------------------------------ building blocks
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

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET of a REAL32 parameter, confirmed by a PARAM_VALUE echo of float32(value)."""
        sysid = self._need_autopilot().sysid
        want = float32(value)
        for attempt in range(self.retries + 1):
            if attempt:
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

    def command(self, command: int, *params: float) -> int:
        """COMMAND_LONG to the vehicle; returns the result (ACCEPTED) or raises ``LinkError``.

        Waits for the COMMAND_ACK of this command from the vehicle's sysid/compid addressed
        to us; re-sends with confirmation + 1 after ``ack_timeout_s`` (``retries`` times); an
        IN_PROGRESS ack keeps waiting (up to 10 s after the latest one) without re-sending.
        """
        sysid = self._need_autopilot().sysid
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        name = command_name(command)
        self._acks.pop(command, None)
        for confirmation in range(self.retries + 1):
            if confirmation:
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

    # ------------------------------------------------------------------ internals
    def _need_autopilot(self) -> AutopilotInfo:
        if self._closed:
            raise LinkError("the vehicle link is closed")
        if self.autopilot is None:
            raise LinkError("not connected: call connect() first")
        return self.autopilot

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
            if self._hb_count <= hb_start or not self.autopilot.armed:
                return False
            if esys_streamed and (
                self._esys_count <= esys_start or self._landed_state == M.MAV_LANDED_STATE_TAKEOFF
            ):
                return False
            return mode is None or self.autopilot.mode == mode

        if not self._pump(deadline - time.monotonic(), reached):
            s = self._sample
            alt = f"{s.alt_m:.2f} m" if s is not None else "unknown (no LOCAL_POSITION_NED)"
            raise LinkError(
                f"MAV_CMD_NAV_TAKEOFF: sysid {info.sysid} did not reach {altitude_m:g} m"
                + (f" in {mode}" if mode else "")
                + f" in time (altitude {alt}, mode {self.autopilot.mode})"
                + self._statustext_hint()
            )

    def _rx_hint(self) -> str:
        bad = self.stats["bad_signature"]
        if bad:
            return f" ({bad} frames failed the signature check: wrong signing key?)"
        if self._signing:
            return " (signing is on: does the vehicle use the same key?)"
        return ""

    def _statustext_hint(self) -> str:
        if not self.statustexts:
            return ""
        return f" (autopilot said: {self.statustexts[-1][1]!r})"

    def _fileno(self) -> int | None:
        fd = getattr(self._conn, "fd", None)
        if fd is None:
            try:
                fd = self._conn.port.fileno()
            except (AttributeError, OSError):
                fd = None
        return fd

    def _send(self, msg) -> None:
        with self._tx_lock:
            if self._closed:
                return
            self._tx.send(msg)

    # ---- sender thread: HEARTBEAT at 1 Hz, PX4 keep-alive setpoints at 20 Hz when enabled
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

    # ---- the one receive path
    def _pump(self, timeout_s: float, until) -> bool:
        """Read and dispatch everything that arrives until ``until()`` holds (True) or
        ``timeout_s`` passes (False). Blocks in select(), never sleeps or spins."""
        if self._closed:
            raise LinkError("the vehicle link is closed")
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while True:
            self._drain()
            if until():
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._wait_readable(remaining)

    def _wait_readable(self, timeout_s: float) -> None:
        if self._fd is None:  # no selectable descriptor (e.g. some serial drivers)
            self._conn.select(min(timeout_s, 0.01))
            return
        try:
            select.select([self._fd], [], [], timeout_s)
        except (OSError, ValueError) as exc:
            raise LinkError(f"connection {self.url!r} failed: {exc}") from exc

    def _drain(self) -> None:
        conn = self._conn
        for _ in range(_MAX_READS_PER_DRAIN):
            try:
                data = self._recv_udpin() if self._udpin else conn.recv(4096)
            except OSError as exc:
                raise LinkError(f"connection {self.url!r} failed: {exc}") from exc
            if not data:
                return
            msgs = self._rx.parse_buffer(data)
            if self._datagrams and self._rx.buf_len() > 0:
                self.stats["truncated"] += 1
                self._rx.buf = bytearray()
                self._rx.buf_index = 0
                self._rx.expected_length = M.HEADER_LEN_V1 + 2
            if msgs:
                now = time.monotonic()
                for m in msgs:
                    self._dispatch(m, now)

    def _recv_udpin(self) -> bytes:
        """One datagram of a udpin connection (b"" if none), noting its sender. Before the
        autopilot is known every sender is a destination, as in pymavlink; afterwards
        datagrams from other addresses are still parsed (the sysid and signing checks
        apply) but counted as ``foreign_datagrams`` and never become destinations."""
        conn = self._conn
        try:
            data, addr = conn.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return b""
        self._rx_addr = addr
        if self.peer_address is None:
            if addr not in conn.clients:
                with self._tx_lock:  # the sender thread iterates conn.clients
                    conn.clients = {*conn.clients, addr}
                    conn.clients_last_alive[addr] = time.time()
        elif addr != self.peer_address:
            self.stats["foreign_datagrams"] += 1
        return data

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
            else:
                stats["ignored_before_connect"] += 1
            return
        if src != self._sysid:
            stats["wrong_system"] += 1
            return
        if m.get_srcComponent() != self._compid:
            stats["other_component"] += 1
            return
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
            self.autopilot = replace(self.autopilot, custom_mode=m.custom_mode, armed=armed)
        elif mtype == "PARAM_VALUE":
            self._param_seq += 1
            self._params[m.param_id] = (self._param_seq, m.param_value)
        elif mtype == "EXTENDED_SYS_STATE":
            self._esys_count += 1
            self._landed_state = m.landed_state
        elif mtype == "STATUSTEXT":
            self.statustexts.append((m.severity, m.text))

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
        self.stats["samples"] += 1
