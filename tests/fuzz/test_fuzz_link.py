"""MAVLink fuzzing of the agent's vehicle link over real UDP (127.0.0.1, OS-chosen ports).

An in-process lock-step SITL flies one ArduCopter through ``MavlinkVehicleLink`` (udpin) while
a hostile peer on its own socket sends >= 100,000 frames to the link's port. A udpin link
reads datagrams from any sender; what that means (and what the link now does about it):

- frames from any address are parsed; those not from the vehicle's sysid/compid, corrupt or
  unknown ones are dropped and counted (``link.stats``);
- since this change, only the address the autopilot's HEARTBEAT came from receives our
  frames (pymavlink alone sends every frame to every address it ever heard from: any sender
  would receive the agent's setpoints, and thousands of senders would slow every send);
- without signing, a sender that forges the vehicle's sysid *can* inject a pose; with MAVLink 2
  signing on both sides it cannot (shown below).

Loopback UDP carries ~30k msg/s per receiver (DESIGN §7): the peer sends in windows of at most
``WINDOW`` datagrams ahead of what the link has read, counted at the socket (a wrapper around
the link's datagram read), so the accounting compares what was sent with what was received.

The exact counts hold only if the attacker and the vehicle are the link's only senders. On
127.0.0.1 they are not always: any process on the machine can send to an OS-chosen port, and on
a shared machine some stream to ports nobody listens on (a SITL whose client has exited), which
the kernel may then hand to the link. So these flights bind a loopback address of their own
(``private_loopback``), where a datagram sent to 127.0.0.1 cannot arrive, and the socket-level
accounting names any third sender before the counts are compared (docs/findings.md).
"""

from __future__ import annotations

import math
import random
import socket
import threading
import time
from collections import Counter

import pytest
from fuzz_testlib import (
    NONFINITE,
    Packer,
    bad_crc,
    base_messages,
    bit_flipped,
    private_loopback,
    random_bytes,
    truncated,
    unknown_id_frame,
)
from link_testlib import T, sitl_and_link
from pymavlink.dialects.v20 import ardupilotmega as M

from swarm_ctl.agent import tick_of
from swarm_ctl.vehicle_link import MavlinkVehicleLink

pytestmark = pytest.mark.timeout(90)

SEED = 99
FRAMES = 100_000
WINDOW = 64  # datagrams in flight towards the link at most
MIN_TICKS = 400
KEY = bytes(range(32))
DROP_STATS = (
    "bad_data",
    "bad_signature",
    "truncated",
    "unknown_id",
    "wrong_system",
    "other_component",
    "ack_not_for_us",
    "nonfinite_telemetry",
    "ignored_before_connect",
)


def _command(k: int) -> tuple[float, float]:
    return 0.8 + 0.4 * math.sin(0.02 * k), 0.25 * math.cos(0.011 * k)


class Counting:
    """Counts the datagrams the link reads from one address (wraps ``_recv_udpin``), and those
    from any address that is neither it nor the vehicle's (``others``, by address)."""

    def __init__(self, link: MavlinkVehicleLink) -> None:
        self.link = link
        self.addr: tuple | None = None
        self.n = 0
        self.others: Counter = Counter()
        self.cond = threading.Condition()
        self._orig = link._recv_udpin
        link._recv_udpin = self._recv

    def _recv(self) -> bytes:
        data = self._orig()
        if data and self.link._rx_addr == self.addr:
            with self.cond:
                self.n += 1
                self.cond.notify_all()
        elif data and self.link._rx_addr != self.link.peer_address:
            self.others[self.link._rx_addr] += 1
        return data

    def wait(self, n: int, timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: self.n >= n, timeout_s)


class Attacker(threading.Thread):
    """Phase "exact": datagrams whose effect on ``link.stats`` is known exactly; then, once
    the flight loop has taken its snapshot, phase "fuzzy": random bytes and bit flips."""

    def __init__(self, dest: tuple[str, int], counting: Counting) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((dest[0], 0))
        self.dest = dest
        counting.addr = self.sock.getsockname()
        self.counting = counting
        self.rng = random.Random(SEED)
        self.other = Packer(7, 1)  # another autopilot's sysid
        self.gimbal = Packer(1, 154)  # the vehicle's sysid, another component
        self.spoof = Packer(1, 1)  # the vehicle's own ids
        self.me = Packer(66, 1)
        self.pool = [self.me.pack(m) for m in base_messages(1)]
        self.sent_datagrams = 0
        self.sent_frames = Counter()
        self.expected = Counter()
        self.exact_done = threading.Event()
        self.snapshot_taken = threading.Event()
        self.error: BaseException | None = None
        self.done = threading.Event()

    def _send(self, data: bytes) -> None:
        if self.sent_datagrams - self.counting.n >= WINDOW:
            assert self.counting.wait(self.sent_datagrams - WINDOW // 2, 10.0), "link stalled"
        self.sock.sendto(data, self.dest)
        self.sent_datagrams += 1

    def _exact_datagram(self) -> None:
        rng = self.rng
        r = rng.random()
        if r < 0.4:  # five valid frames of another system in one datagram
            frames = []
            for _ in range(5):
                msg = rng.choice(
                    [
                        M.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3),
                        M.MAVLink_local_position_ned_message(
                            rng.randrange(1 << 32), *[rng.uniform(-1e6, 1e6)] * 6
                        ),
                        M.MAVLink_attitude_message(0, 0, 0, rng.choice(NONFINITE), 0, 0, 0),
                        M.MAVLink_command_ack_message(400, 0, 0, 0, 245, 191),
                        M.MAVLink_param_value_message(b"GUID_TIMEOUT", 1e30, 9, 1, 0),
                        M.MAVLink_statustext_message(2, b"I am your vehicle"),
                    ]
                )
                frames.append(self.other.pack(msg))
            self.sent_frames["other_system"] += 5
            self.expected["wrong_system"] += 5
            self._send(b"".join(frames))
        elif r < 0.5:  # the vehicle's sysid, another component (a gimbal's "position")
            msg = M.MAVLink_local_position_ned_message(10**9, 50, 50, -50, 0, 0, 0)
            self.sent_frames["other_component"] += 1
            self.expected["other_component"] += 1
            self._send(self.gimbal.pack(msg))
        elif r < 0.6:  # spoofed vehicle ids, non-finite pose: refused even unsigned
            if rng.random() < 0.5:
                msg = M.MAVLink_local_position_ned_message(
                    10**9, rng.choice(NONFINITE), 0, 0, 0, 0, 0
                )
            else:
                msg = M.MAVLink_attitude_message(10**9, 0, 0, rng.choice(NONFINITE), 0, 0, 0)
            self.sent_frames["nonfinite"] += 1
            self.expected["nonfinite_telemetry"] += 1
            self._send(self.spoof.pack(msg))
        elif r < 0.65:  # spoofed vehicle ids, an ack addressed to someone else
            msg = M.MAVLink_command_ack_message(400, 0, 0, 0, 99, 1)
            self.sent_frames["ack_not_for_us"] += 1
            self.expected["ack_not_for_us"] += 1
            self._send(self.spoof.pack(msg))
        elif r < 0.75:
            self.sent_frames["truncated"] += 1
            self.expected["truncated"] += 1
            self._send(truncated(rng, rng.choice(self.pool)))
        elif r < 0.9:
            self.sent_frames["bad_crc"] += 1
            self.expected["bad_data"] += 1
            self._send(bad_crc(rng, rng.choice(self.pool)))
        else:
            self.sent_frames["unknown_id"] += 1
            self.expected["unknown_id"] += 1
            self._send(unknown_id_frame(rng, 66, 1, rng.randrange(256)))

    def run(self) -> None:
        try:
            while sum(self.sent_frames.values()) < FRAMES * 0.7:
                self._exact_datagram()
            self.exact_datagrams = self.sent_datagrams
            self.exact_done.set()
            assert self.snapshot_taken.wait(20.0), "no snapshot"
            while sum(self.sent_frames.values()) < FRAMES:
                rng = self.rng
                if rng.random() < 0.5:
                    data = random_bytes(rng)
                    self.sent_frames["random"] += 1
                else:
                    data = bit_flipped(rng, rng.choice(self.pool))
                    self.sent_frames["bit_flip"] += 1
                self._send(data)
            assert self.counting.wait(self.sent_datagrams, 10.0), "datagrams lost"
        except BaseException as exc:  # surfaced by the test
            self.error = exc
        finally:
            self.done.set()


def _fly(ticks: int | None, hostile: bool, host: str):
    """Fly until ``ticks`` (or, with the attacker, until it is done and MIN_TICKS passed), the
    SITL and the link bound on loopback address ``host``."""
    # alt_tol_m = 0: the climb is over before velocity control (a setpoint during the climb ends
    # ArduCopter's takeoff wherever it is, which would make the two flights differ in altitude)
    with sitl_and_link("ardupilot", link_kw={"alt_tol_m": 0.0}, host=host) as (sitl, link):
        link.connect(timeout_s=5.0)
        link.request_streams(200.0)
        link.prepare(0.5, timeout_s=10.0)
        link.begin_velocity_control()
        att = None
        if hostile:
            counting = Counting(link)
            att = Attacker(link.local_address, counting)
        s = link.next_sample(None, 2.0)
        # zero-velocity warm-up ticks until the SITL holds the sample's tick for our answer:
        # the first setpoint the SITL reads is what makes it gate the vehicle, and until then
        # its clock runs on the wall clock. Two warm-up ticks used to be taken for enough, but
        # a SITL thread that reads the setpoint two ticks late (a loaded machine) starts the
        # gate after the sample the flight began from, and the first command then lands a
        # tick late (1 run in 5 beside two CPU hogs). Zero commands do not move the vehicle:
        # the pose at t0 is the same however many warm-up ticks it took.
        veh = sitl.core.vehicles[0]
        for _ in range(200):
            link.send_velocity(0.0, 0.0, s.time_boot_ms)
            s = link.next_sample(s.time_boot_ms, 2.0)
            if veh.gated and sitl.core.tick == tick_of(s.time_boot_ms, T):
                break
        else:
            raise AssertionError("the SITL never held a tick for the link's answer")
        t0 = s.time_boot_ms
        samples, snap = [], None
        if att:
            att.start()
        k = 0
        while True:
            exact_read = att and att.exact_done.is_set() and counting.n >= att.exact_datagrams
            if exact_read and snap is None:
                snap = Counter({key: link.stats[key] for key in DROP_STATS})
                att.snapshot_taken.set()
            done = att.done.is_set() if att else k >= ticks
            if done and k >= (ticks or MIN_TICKS):
                break
            v, w = _command(k)
            link.send_velocity(v, w, s.time_boot_ms)
            s = link.next_sample(s.time_boot_ms, 2.0)
            assert s is not None, f"no sample after tick {k}"
            samples.append((s.time_boot_ms - t0, s.x_m, s.y_m, s.theta_rad, s.alt_m))
            k += 1
        stats = Counter(link.stats)
        sitl_counters = dict(sitl.core.counters)
    return samples, stats, snap, att, sitl_counters


def test_link_survives_100k_hostile_frames_and_samples_stay_genuine():
    host = private_loopback()
    t0 = time.perf_counter()
    fuzzed, stats, snap, att, sitl_fuzzed = _fly(None, hostile=True, host=host)
    assert att.error is None, att.error
    wall = time.perf_counter() - t0
    clean, clean_stats, _, _, sitl_clean = _fly(len(fuzzed), hostile=False, host=host)
    frames = sum(att.sent_frames.values())
    print(
        f"\nlink: {frames} hostile frames in {att.sent_datagrams} datagrams over {wall:.1f} s "
        f"({len(fuzzed)} ticks flown); by kind {dict(att.sent_frames)}"
        f"\nlink.stats drops {dict((k, stats[k]) for k in DROP_STATS if stats[k])}"
    )
    assert frames >= FRAMES
    # socket level: every datagram sent was read by the link (no loopback loss to excuse), and
    # nobody but the attacker and the vehicle sent any: every drop counted below is the attacker's
    assert att.counting.n == att.sent_datagrams
    assert not att.counting.others, f"third senders (not the attacker): {att.counting.others}"
    assert stats["foreign_datagrams"] == att.sent_datagrams
    # the clean flight drops nothing: every drop below is the attacker's
    assert all(clean_stats[k] == 0 for k in DROP_STATS), clean_stats
    # exact phase: each kind counted exactly under its reason
    assert snap == +att.expected, (snap, att.expected)
    # fuzzy phase: every random / bit-flipped datagram left at least one drop
    fuzzy = att.sent_frames["random"] + att.sent_frames["bit_flip"]
    extra = sum(stats[k] for k in DROP_STATS) - sum(snap.values())
    assert extra >= fuzzy
    # samples are exactly the vehicle's: the fuzzed flight equals the clean one bit for bit
    assert fuzzed == clean and clean[-1][1:3] != clean[0][1:3]
    assert sitl_fuzzed.get("lockstep_timeouts", 0) == sitl_clean.get("lockstep_timeouts", 0) == 0
    att.sock.setblocking(False)
    with pytest.raises(BlockingIOError):
        att.sock.recv(65535)  # the attacker was never a destination of the link's frames


def _forged_pair(packer: Packer, stamp: int) -> list[bytes]:
    return [
        packer.pack(M.MAVLink_attitude_message(stamp, 0, 0, 1.0, 0, 0, 0)),
        packer.pack(M.MAVLink_local_position_ned_message(stamp, 400.0, 300.0, -9.0, 0, 0, 0)),
    ]


@pytest.mark.parametrize("signed", [False, True])
def test_spoofed_vehicle_sysid_injects_a_pose_only_without_signing(signed):
    kw = {"signing_key": KEY, "link_kw": {"signing_key": KEY}} if signed else {}
    host = private_loopback()  # the forged frames are the only foreign datagrams
    with (
        sitl_and_link("ardupilot", host=host, **kw) as (_sitl, link),
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as atk,
    ):
        atk.bind((host, 0))
        link.connect(timeout_s=5.0)
        link.request_streams(50.0)
        s = link.next_sample(None, 2.0)
        assert s is not None and s.alt_m == 0.0
        wrong_key = Packer(1, 1)
        wrong_key.mav.signing.secret_key = b"\x07" * 32
        wrong_key.mav.signing.sign_outgoing = True
        wrong_key.mav.signing.timestamp = link._tx.signing.timestamp + 10**6
        # stamped 1 s ahead, so that the vehicle's own next samples (every 20 ms) do not
        # supersede the forged one before it is read (the unsigned case)
        ahead = s.time_boot_ms + 1000
        forged = [*_forged_pair(Packer(1, 1), ahead)]
        forged += _forged_pair(wrong_key, ahead)  # signed with the wrong key
        for f in forged:
            atk.sendto(f, link.local_address)
        deadline = time.monotonic() + 3.0
        while link.stats["foreign_datagrams"] < len(forged) and time.monotonic() < deadline:
            link.next_sample(s.time_boot_ms, 0.1)
        assert link.stats["foreign_datagrams"] == len(forged)
        got = link.next_sample(s.time_boot_ms, 5.0)
        assert got is not None, dict(link.stats)
        if signed:  # every forged frame refused: the next sample is the vehicle's own
            assert link.stats["bad_data"] == len(forged)
            assert link.stats["bad_signature"] >= 2
            assert (got.x_m, got.y_m, got.alt_m) == (s.x_m, s.y_m, 0.0)
        else:  # the unsigned link believes the forged pose (shown, not endorsed)
            assert (got.time_boot_ms, got.x_m, got.y_m, got.alt_m) == (
                ahead,
                300.0,
                400.0,
                9.0,
            )


def test_udpin_sender_is_not_a_destination_after_connect():
    """Regression: pymavlink's udpin sends every frame to every address it ever received a
    datagram from; one stray datagram made the sender a recipient of the agent's setpoints."""
    host = private_loopback()  # the junk is the only foreign datagram
    with (
        sitl_and_link("ardupilot", host=host) as (sitl, link),
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as atk,
    ):
        atk.bind((host, 0))
        link.connect(timeout_s=5.0)
        atk.sendto(b"\x00junk", link.local_address)
        link.request_streams(100.0)  # commands and acks flow only after the junk was read
        assert link.stats["foreign_datagrams"] == 1 and link.stats["bad_data"] == 1
        s = link.next_sample(None, 2.0)
        link.send_velocity(0.0, 0.0, s.time_boot_ms)
        atk.setblocking(False)
        with pytest.raises(BlockingIOError):
            atk.recv(65535)
        assert link.peer_address == sitl.api_address(0)


@pytest.mark.parametrize("private", [False, True], ids=["127.0.0.1", "private"])
def test_a_bystander_streaming_to_the_port_is_counted_only_on_127_0_0_1(private):
    """The exact counts above assume the attacker and the vehicle are the link's only senders.
    A bystander (another vehicle's telemetry streamed to 127.0.0.1:<the link's port>, as a SITL
    whose client exited keeps sending) lands in the drop counters of a link on 127.0.0.1: 192
    such frames during a loaded full run made ``wrong_system`` 53,577 against the 53,385 sent.
    On a loopback address of the flight's own it never arrives."""
    host = private_loopback() if private else "127.0.0.1"
    other = Packer(2, 1)  # vehicle 1 of another SITL
    n = 96
    with (
        sitl_and_link("ardupilot", host=host) as (_sitl, link),
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as bystander,
    ):
        link.connect(timeout_s=5.0)
        link.request_streams(200.0)
        s = link.next_sample(None, 2.0)
        assert s is not None
        for k in range(n):  # LOCAL_POSITION_NED + ATTITUDE of one tick per datagram
            bystander.sendto(
                other.pack(M.MAVLink_local_position_ned_message(5 * k, 1, 2, -3, 0, 0, 0))
                + other.pack(M.MAVLink_attitude_message(5 * k, 0, 0, 0.3, 0, 0, 0)),
                ("127.0.0.1", link.local_address[1]),
            )
        # the link reads its socket on every wait: 50 samples later every queued datagram is read
        for _ in range(50):
            s = link.next_sample(s.time_boot_ms, 2.0)
            assert s is not None
        if private:
            assert link.stats["foreign_datagrams"] == link.stats["wrong_system"] == 0
        else:
            assert link.stats["foreign_datagrams"] == n
            assert link.stats["wrong_system"] == 2 * n
