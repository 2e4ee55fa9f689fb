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

Layout: this module holds the public API (``VehicleLink``, ``MavlinkVehicleLink``); the class is
composed of one part per seam in ``swarm_ctl/link/`` (wire, telemetry, requests, recipes,
sender). ``tests/sim_world.py`` gives the same class a socket-free wire to the SITL core.

Frames: samples are in the paper's frame (x east, y north, θ ccw from east), converted by
``swarm_common.frames`` only; setpoints are MAV_FRAME_BODY_NED (vx forward = v, yaw rate = −w).
"""

from __future__ import annotations

import collections
import os
import threading
import time
from typing import Protocol, runtime_checkable

from swarm_common.keys import harden_signing
from swarm_ctl.link.common import (
    DEFAULT_SOURCE_SYSTEM,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    RECENT_SAMPLES,
    TYPE_MASK_VEL_YAWRATE,
    AutopilotInfo,
    LinkError,
    VehicleSample,
)
from swarm_ctl.link.recipes import RecipesMixin
from swarm_ctl.link.requests import RequestsMixin
from swarm_ctl.link.sender import SenderMixin
from swarm_ctl.link.telemetry import TelemetryMixin
from swarm_ctl.link.wire import WireMixin
from swarm_ctl.mavlink_util import M, signing_timestamp_now, split_serial_url

__all__ = [
    "TYPE_MASK_VEL_YAWRATE",
    "AutopilotInfo",
    "LinkError",
    "MavlinkVehicleLink",
    "VehicleLink",
    "VehicleSample",
    "agent_source_system",
]


@runtime_checkable
class VehicleLink(Protocol):
    """What the agent needs of a vehicle (``swarm_ctl.agent``). Implementations:
    ``MavlinkVehicleLink`` over any pymavlink connection (UDP, TCP, serial), and the same class
    over the socket-free wire of ``tests/sim_world.py`` (the SITL core in-process); both pass
    the contract suite in ``tests/link``, which checks every member here. Samples are in the
    paper frame (``VehicleSample``)."""

    stats: collections.Counter  # frames refused and events seen, by name
    retries: int  # re-sends of an unacknowledged command (the agent raises it for a big fleet)
    autopilot: AutopilotInfo | None  # what ``connect`` identified; None before

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET ``name`` = ``value``, confirmed by the autopilot's PARAM_VALUE echo."""
        ...

    def connect(self, timeout_s: float = 10.0) -> AutopilotInfo:
        """Wait for the autopilot's HEARTBEAT."""
        ...

    def reconnect(self, timeout_s: float = 30.0) -> AutopilotInfo:
        """After the vehicle went silent: forget its telemetry, wait for a fresh HEARTBEAT."""
        ...

    def request_streams(self, rate_hz: float, *, aux: bool = True, targets: bool = False) -> None:
        """Position and attitude at ``rate_hz`` (with ``targets`` the setpoint in force too)."""
        ...

    def prepare(self, altitude_m: float, timeout_s: float = 60.0) -> None:
        """Take off and hover at ``altitude_m`` (m above home), no planar motion."""
        ...

    def begin_velocity_control(self) -> None:
        """Hand the vehicle to velocity setpoints."""
        ...

    def next_sample(self, after_ms: int | None, timeout_s: float) -> VehicleSample | None:
        """The newest sample stamped after ``after_ms`` (blocks up to ``timeout_s``)."""
        ...

    def latest_sample(self) -> VehicleSample | None:
        """The newest complete sample received so far (reads what is queued; never blocks)."""
        ...

    def flown_commands(
        self, after_ms: int, sample: VehicleSample
    ) -> list[tuple[VehicleSample, tuple[float, float] | None]]:
        """Every sample stamped after ``after_ms`` up to ``sample`` (the ones an agent skipped,
        then ``sample``), each with the velocity setpoint the autopilot reported in force
        over the step that ended at it (v m/s, w rad/s ccw; None if none was reported)."""
        ...

    def send_velocity(
        self, v_m_s: float, w_rad_s: float, time_boot_ms: int, v_left_m_s: float = 0.0
    ) -> None:
        """Forward speed v (m/s), turn rate w (rad/s, ccw) and lateral speed v_left (m/s, body
        left; a multicopter's, 0 for the unicycle) answering sample ``time_boot_ms``."""
        ...

    def control_lost(self) -> str | None:
        """The vehicle's mode if it has left velocity control since ``begin_velocity_control``
        (failsafe, operator), else None."""
        ...

    def velocity_mode(self) -> str:
        """The autopilot mode velocity control flies in ("OFFBOARD", "GUIDED")."""
        ...

    def geofence_breaches(self) -> list[tuple[str, VehicleSample | None]]:
        """The geofence breaches the autopilot announced since the last call (its STATUSTEXT,
        the newest sample when it came), oldest first."""
        ...

    def hold(self) -> None:
        """Stop velocity control and hover."""
        ...

    def land(self, timeout_s: float | None = None) -> None:
        """Land (and with ``timeout_s`` wait until disarmed)."""
        ...

    def close(self) -> None:
        """Release the connection (idempotent)."""
        ...


def agent_source_system(agent_id: int) -> int:
    """A distinct MAVLink source system for agent ``agent_id`` (0..254), never its own
    vehicle's (sysid agent_id + 1, whose heartbeats a link would take for its own echo):
    245 − agent_id for agents 0..121 (124..245), 246..255 for agents 122..131, and
    agent_id − 131 (1..123) from agent 132 on: 255 distinct ids.

    Below MAVSDK's/QGroundControl's 245/255 and above the vehicles' own ids (1..N) up to 122
    vehicles; in a larger swarm an agent's id may be some other vehicle's, which is harmless:
    each agent's link is a UDP pair of its own (the GCS port carries the vehicles only). Pass
    it as ``MavlinkVehicleLink(source_system=...)``.
    """
    if not 0 <= agent_id <= 254:
        raise ValueError(f"agent_id = {agent_id!r}: expected 0..254")
    if agent_id < 122:
        return DEFAULT_SOURCE_SYSTEM - agent_id
    if agent_id < 132:
        return 246 + agent_id - 122
    return agent_id - 131


class MavlinkVehicleLink(RecipesMixin, RequestsMixin, TelemetryMixin, SenderMixin, WireMixin):
    """A MAVLink client for one vehicle (see the module docstring for the recipes).

    url: a mavutil connection string. target_system: the vehicle's sysid (None = the first
    autopilot heard). source_system / source_component: our own ids (give every agent its
    own source_system, e.g. ``agent_source_system(i)``). signing_key: 32-byte MAVLink 2
    signing key (outgoing frames signed with ``signing_link_id``; unsigned or wrongly signed
    incoming frames are dropped and counted). ack_timeout_s / retries: per attempt and number
    of re-sends of a command. pair_tolerance_ms: how far apart the LOCAL_POSITION_NED and
    ATTITUDE stamps of one sample may be (0 = identical, as the lock-step SITL sends them;
    a real autopilot stamps them separately, use ~20). alt_tol_m: altitude reached when within
    this of the target. silence_timeout_s: how long the vehicle may send nothing before the
    link takes it for gone (None: never): a command is not re-sent to a vehicle silent that
    long, and after ``stop_waiting()`` no wait outlasts that silence. wire: instead of
    ``url``, a socket-free connection object with ``write(frame)``, ``recv() -> datagram |
    b""``, ``select(timeout)`` and ``close()`` (``tests/sim_world.py`` puts the SITL core
    behind one); ``url`` is then only its label.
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
        silence_timeout_s: float | None = None,
        baud: int = 57600,
        wire=None,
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
        if silence_timeout_s is not None and not silence_timeout_s > 0:
            raise ValueError(f"silence_timeout_s = {silence_timeout_s!r}: expected > 0 or None")
        self.silence_timeout_s = silence_timeout_s
        self.stats: collections.Counter = collections.Counter()
        self.autopilot: AutopilotInfo | None = None
        self.statustexts: collections.deque[tuple[int, str]] = collections.deque(maxlen=8)
        self.fence_texts: collections.deque[tuple[str, VehicleSample | None]] = collections.deque(
            maxlen=32
        )

        if wire is not None:
            # a socket-free byte pipe (e.g. tests/sim_world.py: SimWire): write(frame),
            # recv() -> one datagram or b"", select(timeout), close(); ``url`` is its label
            self._conn = wire
            datagrams = True
        else:
            from pymavlink import mavutil  # lazy: mavutil's import sets MAVLINK_DIALECT

            device, baud = split_serial_url(url, baud)
            try:
                self._conn = mavutil.mavlink_connection(
                    device,
                    baud=baud,
                    source_system=source_system,
                    source_component=source_component,
                )
            except (OSError, ValueError) as exc:
                raise LinkError(f"cannot open {url!r}: {exc}") from exc
            datagrams = isinstance(self._conn, mavutil.mavudp)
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
        self._datagrams = datagrams
        # udpin: pymavlink sends every frame to *every* address it ever received a datagram
        # from; we read the datagrams ourselves and, once the autopilot is identified, send
        # only to the address its HEARTBEAT came from (see _recv_udpin).
        self._udpin = self._datagrams and bool(getattr(self._conn, "udp_server", False))
        self._rx_addr: tuple | None = None
        self.peer_address: tuple | None = None
        self._tx_lock = threading.Lock()
        self._closed = False
        # silence: when the vehicle was last heard (the link's opening before it ever was);
        # stop_waiting() sets the flag and writes to the pipe a blocked select() also watches
        self._heard_s = time.monotonic()
        self._stop_waits = False
        self._waker_r, self._waker_w = os.pipe()
        self._waker_lock = threading.Lock()
        os.set_blocking(self._waker_r, False)
        os.set_blocking(self._waker_w, False)
        # state fed by the receive path
        self._sysid: int | None = None
        self._compid = 1
        self._hb_count = 0
        self._engaged_hb: int | None = None  # heartbeat count when velocity control began
        self._acks: dict[int, object] = {}
        self._params: dict[str, tuple[int, float]] = {}
        self._param_seq = 0
        self._landed_state: int | None = None
        self._esys_count = 0
        self._lpn = None
        self._att = None
        self._sample: VehicleSample | None = None
        # the last samples and reported setpoints (POSITION_TARGET_LOCAL_NED), oldest first:
        # flown_commands() pairs them for an agent that skipped samples (real time, late)
        self._recent: collections.deque[VehicleSample] = collections.deque(maxlen=RECENT_SAMPLES)
        self._targets: collections.deque[tuple] = collections.deque(maxlen=RECENT_SAMPLES)
        # sender thread (heartbeat, PX4 keep-alive setpoints)
        self._sender: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._keepalive = False
        self._keepalive_sent = 0
        self._keepalive_ready = threading.Event()

    def __enter__(self) -> MavlinkVehicleLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
