"""MAVLink 2 signing above the socket: a signed lock-step flight over real UDP while an
unsigned and a wrongly signed attacker flood the vehicle's port with arm/disarm/mode/land
commands and velocity setpoints (spoofing the agent's sysid/compid and timing its setpoints).

The flight must be bit-identical to the same flight without attackers, the SITL must count
every attacker frame as rejected, the link must never see an ack it did not ask for, and the
attackers must never hear from the vehicle. Negative control: without signing the same
unsigned attacker is acked, commands the vehicle and captures its telemetry.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, field

import pytest

from sitl_sim.config import SitlConfig, VehicleConfig
from sitl_sim.mav import M, signing_timestamp_now
from sitl_sim.server import Sitl
from swarm_common import keys
from swarm_ctl.vehicle_link import MavlinkVehicleLink

pytestmark = pytest.mark.timeout(40)

T = 0.005
SECRET = bytes(range(100, 132))
KEY = keys.vehicle_key(SECRET, 1)  # vehicle sysid 1
INSIDER_KEY = keys.vehicle_key(SECRET, 2)  # a real key of the swarm, but another vehicle's
POSE0 = (1.0, -2.0, 0.3)
TICKS = 150
VEL_YAWRATE = 1479


def _command(x: float, y: float, th: float) -> tuple[float, float]:
    """A state-feedback command: the flight depends only on the poses the vehicle reports."""
    return 1.0 + 0.5 * math.sin(3.0 * x), 0.4 * math.cos(2.0 * y + th)


@dataclass
class Attacker:
    """A UDP sender (own thread) spoofing the link's sysid/compid, unsigned or signed with a
    wrong key, that knows the latest sample stamp (the worst case: it can time its setpoints)."""

    target: tuple[str, int]  # the vehicle's API port
    link_addr: tuple[str, int]  # the agent's port (forged telemetry)
    src: tuple[int, int]
    key: bytes | None
    stamp: list[int]  # shared: [latest time_boot_ms seen by the flight]
    forge_telemetry: bool = False  # also send forged vehicle telemetry to the link's port
    sent_to_vehicle: int = 0
    sent_at: list[int] = field(default_factory=list)  # sent_to_vehicle at flight start, middle, end
    received: int = 0
    stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.mav = M.MAVLink(None, *self.src)
        self.vehicle_mav = M.MAVLink(None, 1, 1)  # forged telemetry "from the vehicle"
        for mav in (self.mav, self.vehicle_mav):
            if self.key is not None:
                mav.signing.secret_key = self.key
                mav.signing.sign_outgoing = True
                mav.signing.link_id = 0
                mav.signing.timestamp = signing_timestamp_now()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def messages(self, k: int) -> list:
        stamp = self.stamp[0]
        cmd = M.MAVLink_command_long_message
        return [
            cmd(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),  # force disarm
            cmd(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0),  # ArduCopter LAND
            cmd(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0),
            cmd(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
            M.MAVLink_set_position_target_local_ned_message(
                stamp + round(T * 1000) * (k % 2), 1, 1, M.MAV_FRAME_BODY_NED, VEL_YAWRATE,
                0, 0, 0, -3.0, 0, 0, 0, 0, 0, 0, 2.0,
            ),
        ]  # fmt: skip

    def _run(self) -> None:
        k = 0
        while not self.stop.is_set():
            for msg in self.messages(k):
                self.sock.sendto(self._pack(self.mav, msg), self.target)
                self.sent_to_vehicle += 1
            if self.forge_telemetry:
                forged = M.MAVLink_local_position_ned_message(self.stamp[0] + 5, 9, 9, -5, 0, 0, 0)
                self.sock.sendto(self._pack(self.vehicle_mav, forged), self.link_addr)
            k += 1
            try:  # doubles as the pacing (~2 ms per round)
                self.sock.recvfrom(65535)
                self.received += 1
            except TimeoutError:
                pass

    @staticmethod
    def _pack(mav, msg) -> bytes:
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def __enter__(self) -> Attacker:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


def _sitl(link: MavlinkVehicleLink, signed: bool) -> Sitl:
    port = link.local_address[1]
    vehicle = VehicleConfig(pose=POSE0, signing_key=KEY if signed else None, frame="unicycle")
    cfg = SitlConfig(
        vehicles=(vehicle,),
        dt_s=T,
        api_local_port_base=0,
        api_remote_port_base=port,
        gcs_enabled=False,
        clock="lockstep",
        speed_factor=4.0,  # setup faster than real time; the velocity flight is lock-step
        lockstep_timeout_s=10.0,  # compared bit for bit: a loaded machine must not skip a tick
        start_unix_s=1_700_000_000.0,
    )
    return Sitl(cfg).start()


def _wait(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)  # polling a condition, not synchronising
    return cond()


def _attacked_since_last_mark(attackers: list[Attacker]) -> None:
    """Hold the (lock-step) flight until every attacker has sent since its last mark: on an
    idle machine half the flight takes ~40 ms, which a loaded machine may give an attacker's
    thread no CPU in; waiting here changes nothing the flight computes."""
    for a in attackers:
        if a.sent_at:
            _wait(lambda a=a: a.sent_to_vehicle > a.sent_at[-1], 5.0)


def _flight(attack: bool):
    """Fly TICKS lock-step ticks; returns (poses, link stats, vehicle counters, attackers)."""
    link = MavlinkVehicleLink("udpin:127.0.0.1:0", signing_key=KEY, ack_timeout_s=0.5)
    sitl = _sitl(link, signed=True)
    attackers: list[Attacker] = []
    stamp = [0]
    try:
        info = link.connect(timeout_s=5.0)
        assert (info.autopilot, info.sysid) == ("ardupilot", 1)
        if attack:
            src = (link.source_system, link.source_component)  # spoof the agent itself
            target, link_addr = sitl.api_address(0), link.local_address
            attackers = [
                Attacker(target, link_addr, src, None, stamp).__enter__(),
                Attacker(target, link_addr, src, INSIDER_KEY, stamp).__enter__(),
            ]
        link.request_streams(200.0)
        link.prepare(1.0, timeout_s=15.0)
        link.begin_velocity_control()
        s = link.next_sample(None, timeout_s=2.0)
        poses = []
        for k in range(TICKS):
            if k in (0, TICKS // 2):  # how much each attacker has sent, for the premise
                _attacked_since_last_mark(attackers)
                for a in attackers:
                    a.sent_at.append(a.sent_to_vehicle)
            stamp[0] = s.time_boot_ms
            poses.append((s.x_m, s.y_m, s.theta_rad))
            link.send_velocity(*_command(s.x_m, s.y_m, s.theta_rad), s.time_boot_ms)
            s = link.next_sample(s.time_boot_ms, timeout_s=2.0)
            assert s is not None, f"no sample after tick {k}"
        poses.append((s.x_m, s.y_m, s.theta_rad))
        _attacked_since_last_mark(attackers)
        for a in attackers:
            a.sent_at.append(a.sent_to_vehicle)
        link.hold()
        armed_mode = (link.autopilot.armed, link.autopilot.mode)
        for a in attackers:
            a.stop.set()
            a.thread.join(2.0)
        sent = sum(a.sent_to_vehicle for a in attackers)
        veh = sitl.core.vehicles[0].counters

        def all_counted() -> bool:
            return veh.get("rx_unsigned", 0) + veh.get("rx_bad_signature", 0) >= sent

        assert _wait(all_counted, 5.0), (sent, dict(veh))
        counters = dict(veh)
        link_stats = dict(link.stats)
    finally:
        for a in attackers:
            a.__exit__()
        link.close()
        sitl.stop()
    assert sitl.error is None, sitl.error
    return poses, link_stats, counters, attackers, armed_mode


def _moving(poses):
    """The poses from the first one that differs from its predecessor (the flight proper)."""
    start = next(i for i in range(1, len(poses)) if poses[i] != poses[i - 1]) - 1
    return poses[start:]


def test_signed_flight_is_bit_identical_under_unsigned_and_wrongly_signed_attack():
    base_poses, base_link, base_veh, _, base_state = _flight(attack=False)
    poses, link_stats, veh, attackers, state = _flight(attack=True)
    unsigned, insider = attackers
    # premise: the attack happened, during the whole velocity flight (both halves), from both
    # attackers (how many frames depends on the CPU share their thread gets, not on the code)
    for a in (unsigned, insider):
        start, mid, end = a.sent_at
        assert start < mid < end and a.sent_to_vehicle >= 50, a.sent_at
    # the flight: it moved, and the attacked one is bit-identical to the clean one
    base, attacked = _moving(base_poses), _moving(poses)
    assert len(base) >= TICKS - 3, len(base)
    assert math.dist(base[0][:2], base[-1][:2]) > 0.5, (base[0], base[-1])
    n = min(len(base), len(attacked))
    first = next((i for i in range(n) if attacked[i] != base[i]), None)
    assert n >= TICKS - 3 and first is None, (n, first)
    assert state == base_state == (True, "GUIDED"), (state, base_state)  # never disarmed/LAND
    # the SITL rejected and counted every attacker frame (and only those)
    assert base_veh.get("rx_unsigned", 0) == 0 and base_veh.get("rx_bad_signature", 0) == 0, (
        base_veh
    )
    assert veh["rx_unsigned"] == unsigned.sent_to_vehicle, (veh, unsigned.sent_to_vehicle)
    assert veh["rx_bad_signature"] == insider.sent_to_vehicle, (veh, insider.sent_to_vehicle)
    own = veh["rx_messages"] - base_veh["rx_messages"]
    assert own in range(-20, 21), (veh, base_veh)  # the same own traffic
    # the link saw exactly the acks of its own commands, none for the attackers' commands
    acks = {k: v for k, v in link_stats.items() if k.startswith("ack_")}
    base_acks = {k: v for k, v in base_link.items() if k.startswith("ack_")}
    assert acks == base_acks == {"ack_MAV_RESULT_ACCEPTED": link_stats["commands"]}, (
        link_stats,
        base_link,
    )
    assert link_stats["commands"] == base_link["commands"], (link_stats, base_link)
    # the vehicle never answered the attackers: its peer stayed the link
    assert unsigned.received == 0 and insider.received == 0, (unsigned.received, insider.received)


def test_negative_control_without_signing_the_attacker_is_obeyed_and_hijacks_telemetry():
    link = MavlinkVehicleLink("udpin:127.0.0.1:0", ack_timeout_s=0.5)
    sitl = _sitl(link, signed=False)
    try:
        link.connect(timeout_s=5.0)
        src = (link.source_system, link.source_component)
        a = Attacker(sitl.api_address(0), link.local_address, src, None, [0])
        try:
            arm = M.MAVLink_command_long_message(
                1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
            a.sock.sendto(a._pack(a.mav, arm), a.target)
            a.sock.settimeout(2.0)
            rx = M.MAVLink(None, 250, 1)
            deadline = time.monotonic() + 3.0
            ack = None
            while ack is None and time.monotonic() < deadline:
                data, _ = a.sock.recvfrom(65535)
                acks = [m for m in rx.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]
                ack = acks[0] if acks else None
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
            assert sitl.core.vehicles[0].armed
            # the unsigned sender became the vehicle's peer: the telemetry now goes to it
            assert sitl.api_peers[0] == a.sock.getsockname()[:2]
        finally:
            a.sock.close()
    finally:
        link.close()
        sitl.stop()


def test_link_survives_one_forged_far_future_frame():
    """pymavlink stores the signing timestamp before it checks the signature: without
    ``swarm_common.keys.harden_signing`` on the link's parser one forged far-future frame locks the
    vehicle's genuine telemetry out (reproduced; vehicle_link applies it since 12b1dc1)."""
    link = MavlinkVehicleLink("udpin:127.0.0.1:0", signing_key=KEY, ack_timeout_s=0.5)
    sitl = _sitl(link, signed=True)
    try:
        link.connect(timeout_s=5.0)
        link.request_streams(100.0)
        first = link.next_sample(None, timeout_s=2.0)
        assert first is not None
        forger = M.MAVLink(None, 1, 1)  # the vehicle's sysid/compid, API link id 0
        forger.signing.secret_key, forger.signing.sign_outgoing = INSIDER_KEY, True
        forger.signing.timestamp = (1 << 48) - 2
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            frame = M.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(forger)
            s.sendto(frame, ("127.0.0.1", link.local_address[1]))
        later = link.next_sample(first.time_boot_ms + 200, timeout_s=2.0)
        assert link.stats["bad_signature"] >= 1  # premise: the forged frame arrived
        assert later is not None, "the forged frame locked the vehicle's telemetry out"
    finally:
        link.close()
        sitl.stop()
