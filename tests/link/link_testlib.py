"""Helpers of the vehicle-link tests: a SITL on OS-chosen ports, a scripted fake autopilot,
and the unicycle recomputation the lock-step flights are checked against."""

from __future__ import annotations

import contextlib
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator

from pymavlink.dialects.v20 import ardupilotmega as M
from sim_world import SimWorld

from sitl_sim.config import SitlConfig
from sitl_sim.server import Sitl
from swarm_ctl.mavlink_util import float32
from swarm_ctl.vehicle_link import MavlinkVehicleLink

T = 0.005  # the SITL's dt_s, kept at its default


BACKENDS = ("udp", "sim")  # every link contract runs over both


@contextlib.contextmanager
def sitl_and_link(
    personality: str,
    *,
    backend: str = "udp",
    link_kw: dict | None = None,
    host: str = "127.0.0.1",
    **sitl_kw,
) -> Iterator[tuple[Sitl | SimWorld, MavlinkVehicleLink]]:
    """A one-vehicle lock-step SITL and a link to it: ``"udp"``, the SITL server sending to a
    link bound on udpin:<host>:<OS port> (the SITL bound on ``host`` too); ``"sim"``, the same
    SITL core in-process behind a socket-free wire (``tests/sim_world.py``). Either has
    ``.core`` (the ``SitlCore``)."""
    sitl_kw.setdefault("frame", "unicycle")  # the contract compares with the paper's unicycle
    sitl_kw.setdefault("clock", "lockstep")  # the link opts into lock-step, as the agent does
    # a tick waits for its setpoint this long (wall s): these flights are compared bit for bit,
    # and on a loaded machine a test thread can be off the CPU for longer than the default 0.5 s
    sitl_kw.setdefault("lockstep_timeout_s", 10.0)
    if backend == "sim":
        sitl_kw.pop("gcs_enabled", None)
        sitl_kw.setdefault("clock", "lockstep")
        sitl_kw.setdefault("frame", "unicycle")  # the contract compares with the unicycle
        cfg = SitlConfig.fleet(1, personality, dt_s=T, gcs_enabled=False, **sitl_kw)
        world = SimWorld(cfg).start()
        link = world.link(0, **{"ack_timeout_s": 0.5, **(link_kw or {})})
        try:
            yield world, link
        finally:
            link.close()
            world.stop()
        assert world.error is None, world.error
        return
    link = MavlinkVehicleLink(f"udpin:{host}:0", **{"ack_timeout_s": 0.5, **(link_kw or {})})
    port = link.local_address[1]
    sitl_kw.setdefault("gcs_enabled", False)
    sitl_kw.setdefault("host", host)
    sitl_kw.setdefault("api_remote_host", host)
    cfg = SitlConfig.fleet(
        1, personality, dt_s=T, api_local_port_base=0, api_remote_port_base=port, **sitl_kw
    )
    sitl = Sitl(cfg).start()
    try:
        yield sitl, link
    finally:
        link.close()
        sitl.stop()
    assert sitl.error is None, sitl.error


def predict(x: float, y: float, th: float, v: float, w: float, d1=0.0, d2=0.0):
    """One step of the paper's unicycle (5) in float64 from a sample, with the float32
    commands the vehicle received: X(k+1) = X + T Λ(θ)(u + d)."""
    v32, w32 = float32(v), -float32(-w)
    return (
        x + T * (v32 + d1) * math.cos(th),
        y + T * (v32 + d1) * math.sin(th),
        th + T * (w32 + d2),
    )


def angle_diff(a: float, b: float) -> float:
    return (a - b + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------- fake autopilot

Handler = Callable[["FakeAutopilot", object], None]


class FakeAutopilot:
    """A scripted MAVLink peer on 127.0.0.1 (its own thread): heartbeats from ``sources``
    every 50 ms once a client has spoken, and ``handler(fake, msg)`` for every COMMAND_LONG /
    PARAM_SET it receives. The link connects with ``udpout:127.0.0.1:<fake.port>``."""

    def __init__(
        self,
        handler: Handler | None = None,
        sources: tuple[tuple[int, int, int, int], ...] = (
            (1, 1, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA),
        ),
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.handler = handler
        self.sources = sources
        self.codecs: dict[tuple[int, int], M.MAVLink] = {}
        self.rx = M.MAVLink(None, 1, 1)
        self.rx.robust_parsing = True
        self.peer: tuple[str, int] | None = None
        self.received: list = []
        self.later: list[tuple[float, object, tuple[int, int]]] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def codec(self, src: tuple[int, int]) -> M.MAVLink:
        if src not in self.codecs:
            self.codecs[src] = M.MAVLink(None, *src)
        return self.codecs[src]

    def send(self, msg, src: tuple[int, int] = (1, 1), delay_s: float = 0.0) -> None:
        """Send a message (or raw bytes) as system/component ``src``, now or after a delay."""
        if delay_s > 0:
            with self.lock:
                self.later.append((time.monotonic() + delay_s, msg, src))
            return
        if self.peer is None:
            return
        data = msg if isinstance(msg, bytes | bytearray) else msg.pack(self.codec(src))
        if not isinstance(msg, bytes | bytearray):
            c = self.codec(src)
            c.seq = (c.seq + 1) % 256
        self.sock.sendto(bytes(data), self.peer)

    def ack(self, command: int, result: int, src=(1, 1), target=None, delay_s: float = 0.0):
        ts, tc = target if target is not None else (self.client_ids or (0, 0))
        self.send(M.MAVLink_command_ack_message(command, result, 0, 0, ts, tc), src, delay_s)

    @property
    def client_ids(self) -> tuple[int, int] | None:
        for m in self.received:
            return m.get_srcSystem(), m.get_srcComponent()
        return None

    def commands(self, command: int) -> list:
        return [m for m in self.received if m.get_type() == "COMMAND_LONG" and m.command == command]

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            r, _, _ = select.select([self.sock], [], [], 0.01)
            if r:
                data, addr = self.sock.recvfrom(65535)
                self.peer = addr
                for m in self.rx.parse_buffer(data) or []:
                    if m.get_type() == "BAD_DATA":
                        continue
                    self.received.append(m)
                    if m.get_type() in ("COMMAND_LONG", "PARAM_SET") and self.handler:
                        self.handler(self, m)
            now = time.monotonic()
            if self.peer is not None and now >= next_hb:
                for sysid, compid, mav_type, autopilot in self.sources:
                    hb = M.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, 3, 3)
                    self.send(hb, (sysid, compid))
                next_hb = now + 0.05
            with self.lock:
                due = [x for x in self.later if x[0] <= now]
                self.later = [x for x in self.later if x[0] > now]
            for _, msg, src in due:
                self.send(msg, src)
