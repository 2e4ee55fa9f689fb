"""``MavlinkVehicleLink`` as its parts see it, for the type checker (nothing here runs).

The link's mixins (``wire``, ``telemetry``, ``requests``, ``recipes``, ``sender``) share one
object's state, set up in ``swarm_ctl.vehicle_link.MavlinkVehicleLink.__init__``, and call
one another's methods. ``LinkParts`` declares that shared surface once; every mixin derives
from it while type checking and from ``object`` at run time (the MRO stays as it was)::

    if TYPE_CHECKING:
        from swarm_ctl.link.parts import LinkParts as _Link
    else:
        _Link = object

A plain class with abstract methods, not a ``Protocol``: mypy takes ``self.x = ...`` in a
class that names a Protocol as its base for a new definition of ``x`` (the same choice as
``sitl_sim.parts``).
"""

from __future__ import annotations

import collections
import threading
from abc import abstractmethod
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from swarm_common import mavfast
    from swarm_ctl.link.common import AutopilotInfo, Message, VehicleSample


class LinkParts:
    """The state and methods of one vehicle link that its parts share."""

    # ---------------------------------------------------------------- configuration
    url: str
    target_system: int | None
    source_system: int
    source_component: int
    ack_timeout_s: float
    retries: int
    pair_tolerance_ms: int
    alt_tol_m: float
    silence_timeout_s: float | None
    # ---------------------------------------------------------------- public state
    stats: collections.Counter[str]
    autopilot: AutopilotInfo | None
    statustexts: collections.deque[tuple[int, str]]
    # the autopilot's geofence breaches: (its STATUSTEXT, the newest sample when it came)
    fence_texts: collections.deque[tuple[str, VehicleSample | None]]
    peer_address: tuple | None  # (host, port) of the autopilot, udpin only
    # ---------------------------------------------------------------- the wire
    _conn: Any  # a pymavlink connection, or a socket-free wire (swarm_ctl.vehicle_link)
    _tx: Any  # pymavlink MAVLink codecs: sending (under _tx_lock), parsing
    _rx: Any
    _signing: bool
    _fd: int | None
    _datagrams: bool
    _udpin: bool
    _rx_addr: tuple | None
    _tx_lock: threading.Lock
    _closed: bool
    _heard_s: float
    _stop_waits: bool
    _waker_r: int
    _waker_w: int
    _waker_lock: threading.Lock
    # ---------------------------------------------------------------- fed by the receive path
    _sysid: int | None
    _compid: int
    _hb_count: int
    _engaged_hb: int | None
    _acks: dict[int, Any]  # command -> its latest COMMAND_ACK (a pymavlink message)
    _params: dict[str, tuple[int, float]]  # name -> (receive sequence number, value)
    _param_seq: int
    _landed_state: int | None
    _esys_count: int
    _lpn: Message | None  # the latest LOCAL_POSITION_NED
    _att: Message | None  # the latest ATTITUDE
    _sample: VehicleSample | None
    _recent: collections.deque[VehicleSample]
    _targets: collections.deque[tuple]  # (time_boot_ms, frame, type_mask, vx, vy, yaw_rate)
    # ---------------------------------------------------------------- the sender thread
    _sender: threading.Thread | None
    _stop: threading.Event
    _wake: threading.Event
    _keepalive: bool
    _keepalive_sent: int
    _keepalive_ready: threading.Event

    # ---------------------------------------------------------------- wire
    @abstractmethod
    def _pump(self, timeout_s: float, until: Callable[[], bool]) -> bool: ...
    @abstractmethod
    def _send(self, msg: Message) -> None: ...
    @abstractmethod
    def _send_fast(self, sp: mavfast.MessageSpec, values: tuple) -> None: ...
    @abstractmethod
    def _rx_hint(self) -> str: ...
    @abstractmethod
    def silent_for_s(self) -> float: ...
    @abstractmethod
    def vehicle_gone(self) -> bool: ...

    # ---------------------------------------------------------------- telemetry
    @abstractmethod
    def _dispatch(self, m: Message, now: float) -> None: ...
    @abstractmethod
    def _statustext_hint(self) -> str: ...
    @abstractmethod
    def next_sample(self, after_ms: int | None, timeout_s: float) -> VehicleSample | None: ...

    # ---------------------------------------------------------------- requests
    @abstractmethod
    def _need_autopilot(self) -> AutopilotInfo: ...
    @abstractmethod
    def command(self, command: int, *params: float) -> int: ...
    @abstractmethod
    def set_param(self, name: str, value: float) -> None: ...
    @abstractmethod
    def set_mode(self, mode: str) -> None: ...
    @abstractmethod
    def arm(self) -> None: ...

    # ---------------------------------------------------------------- sender
    @abstractmethod
    def _start_sender(self) -> None: ...
    @abstractmethod
    def _set_keepalive(self, on: bool) -> None: ...
