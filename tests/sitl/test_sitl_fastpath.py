"""The SITL's per-tick fast paths give the numbers and bytes of the plain paths they replace."""

from __future__ import annotations

import numpy as np
import pytest
from sitl_testlib import Client, lockstep_config

from sitl_sim import mav as sitl_mav
from sitl_sim import telemetry as sitl_telemetry
from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from swarm_common.frames import paper_to_ned
from swarm_common.vehicle import VehicleState


def test_fleet_ned_equals_paper_to_ned_per_vehicle():
    """SitlCore.ned() (one numpy pass per tick) == paper_to_ned and increment / T, exactly,
    for headings far outside (−π, π] too (θ is unwrapped)."""
    rng = np.random.default_rng(7)
    core = SitlCore(lockstep_config(9))
    pose = np.column_stack(
        [rng.uniform(-50, 50, 9), rng.uniform(-50, 50, 9), rng.uniform(-40, 40, 9)]
    )
    pose[0, 2] = np.pi / 2.0 - np.pi  # yaw exactly at the wrap boundary
    inc = rng.normal(0, 0.01, (9, 3))
    core.state = VehicleState(pose=pose, vel=np.zeros((9, 2)))
    core.last_increment = inc
    core.tick += 1  # a new tick: ned() recomputes
    ned, vel = core.ned()
    for i in range(9):
        assert ned[i] == paper_to_ned(*pose[i].tolist())
        dt = core.dt_s
        assert vel[i] == (inc[i, 1] / dt, inc[i, 0] / dt, -inc[i, 2] / dt)


# ----------------------------------------------------------------- the codec's fast paths
KEY = bytes(range(1, 33))


def _disable_fast_paths(monkeypatch) -> None:
    """Everything through pymavlink, as before the fast paths."""
    monkeypatch.setattr(sitl_mav, "FAST_RX", {})
    monkeypatch.setattr(sitl_telemetry, "FAST_TX", {})


def _flight(personality: str, signed: bool, tmp_path, datagrams=None) -> dict:
    """A 2-vehicle lock-step flight (ground ticks, climb, 60 answered ticks with random
    setpoints, then ``datagrams`` of hostile input): every byte out and the end state."""
    cfg = lockstep_config(
        2, personality, signing_key=KEY if signed else None, log_dir=str(tmp_path),
        tlog_timestamps="sim",
    )  # fmt: skip
    core = SitlCore(cfg)
    for v in core.vehicles:  # fixed signing clocks: both runs sign alike
        for ch in v.channels.values():
            if ch.signing:
                ch.mav.signing.timestamp = 1_000_000_000
    if core.gcs_channel.signing:
        core.gcs_channel.mav.signing.timestamp = 1_000_000_000
    out: list[bytes] = []
    clients = []
    for i in range(2):
        c = Client(core, i)
        if signed:
            c.mav.signing.secret_key = KEY
            c.mav.signing.link_id = 5
            c.mav.signing.timestamp = 2_000_000_000
            c.mav.signing.sign_outgoing = True
        clients.append(c)
    raw_replies = []

    def send(c, msg):
        raw_replies.extend(core.handle(c.index, c.pack(msg)))

    for c in clients:
        for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE,
                       M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED):  # fmt: skip
            send(
                c, M.MAVLink_command_long_message(c.target, 1, 511, 0, msg_id, 5000, 0, 0, 0, 0, 0)
            )
    for _ in range(10):  # on the ground: zero velocities (the payload's zeros truncated)
        api, gcs = core.telemetry()
        out.extend(f for frames in api for f in frames)
        out.extend(gcs)
        core.advance()
    for c in clients:
        if personality == "ardupilot":
            send(c, M.MAVLink_command_long_message(c.target, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0))
            send(c, M.MAVLink_command_long_message(c.target, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            send(c, M.MAVLink_command_long_message(c.target, 1, 22, 0, 0, 0, 0, 0, 0, 0, 0.3))
        else:
            core.vehicles[c.index].params["MIS_TAKEOFF_ALT"] = 0.3
            send(c, M.MAVLink_command_long_message(c.target, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            nan = float("nan")
            send(c, M.MAVLink_command_long_message(c.target, 1, 22, 0, *([nan] * 7)))
    rng = np.random.default_rng(3)
    for k in range(400):
        api, gcs = core.telemetry()
        out.extend(f for frames in api for f in frames)
        out.extend(gcs)
        for c in clients:
            v = core.vehicles[c.index]
            if (v.in_air and not v.takeoff_active) or k > 150:
                vx, yr, vz = rng.uniform(-1, 1, 3)
                frame = (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_LOCAL_NED)[k % 2]
                send(c, M.MAVLink_set_position_target_local_ned_message(
                    core.stamp_ms, c.target, 1, frame, 1479, 0, 0, 0, vx, 0.0, vz * 0.1,
                    0, 0, 0, 0, yr))  # fmt: skip
        if personality == "px4" and k == 250:
            for c in clients:
                send(c, M.MAVLink_command_long_message(c.target, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0))
        if core.released() or not core.gated():
            core.advance()
        else:
            core.advance(timed_out=True)
    for i, d in datagrams or ():
        raw_replies.extend(core.handle(i, d))
    for c in clients:
        send(c, M.MAVLink_set_position_target_local_ned_message(
            core.stamp_ms, c.target, 1, 8, 1479, 0, 0, 0, 0.25, 0, 0, 0, 0, 0, 0, 0.5))  # fmt: skip
    core.advance()
    core.close()
    gated = sum(v.counters["sp_accepted"] for v in core.vehicles)
    return {
        "frames": out,
        "replies": raw_replies,
        "pose": core.state.pose.tolist(),
        "counters": [dict(v.counters) for v in core.vehicles],
        "tlogs": {p.name: p.read_bytes() for p in sorted(tmp_path.glob("*.tlog"))},
        "plant": (tmp_path / "plant.csv").read_text(),
        "accepted": gated,
    }


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
@pytest.mark.parametrize("signed", [False, True])
def test_fast_paths_give_pymavlinks_bytes_and_the_same_flight(personality, signed, tmp_path,
                                                              monkeypatch):  # fmt: skip
    """Telemetry bytes, replies, .tlogs, plant log, counters and poses of a flight are the
    same with the fast paths as all through pymavlink (signed and unsigned)."""
    taken = {"rx": 0, "tx": 0}
    decode, pack_fast = sitl_mav.mavfast.decode, sitl_mav.Channel.pack_fast

    def spy_decode(*a, **kw):
        msgs, off = decode(*a, **kw)
        taken["rx"] += len(msgs)
        return msgs, off

    def spy_pack(self, *a):
        taken["tx"] += 1
        return pack_fast(self, *a)

    with monkeypatch.context() as mp:
        mp.setattr(sitl_mav.mavfast, "decode", spy_decode)
        mp.setattr(sitl_mav.Channel, "pack_fast", spy_pack)
        fast = _flight(personality, signed, tmp_path / "fast")
    assert fast["accepted"] > 200  # the flight was flown by setpoints
    assert taken["rx"] >= fast["accepted"] and taken["tx"] >= 4 * 400  # on the fast paths
    n_sample = sum(1 for f in fast["frames"] if f[7] in (30, 32))
    assert n_sample >= 4 * 400  # LOCAL_POSITION_NED + ATTITUDE of every tick, both vehicles
    n_target = sum(1 for f in fast["frames"] if f[7] == 85)
    assert n_target >= 200  # POSITION_TARGET_LOCAL_NED of every tick flown by a setpoint
    with monkeypatch.context() as mp:
        _disable_fast_paths(mp)
        slow = _flight(personality, signed, tmp_path / "slow")
    for key in ("frames", "replies", "pose", "counters", "tlogs", "plant"):
        assert fast[key] == slow[key], key


def _sp(c: Client, stamp: int, vx: float = 0.5):
    return c.pack(M.MAVLink_set_position_target_local_ned_message(
        stamp, c.target, 1, 8, 1479, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, 0.1))  # fmt: skip


@pytest.mark.parametrize("signed", [False, True])
def test_malformed_and_mixed_datagrams_count_as_before(signed, tmp_path, monkeypatch):
    """Hostile datagrams after the flight (bad CRC, truncated, unknown id, a setpoint glued
    to other messages or to garbage, wrongly signed, unsigned, replayed) leave the same
    counters, replies and state with the fast path as without it: malformed frames dropped
    and counted, signing checks unchanged."""

    def hostile() -> list[tuple[int, bytes]]:
        core = SitlCore(lockstep_config(1))  # only a codec for the clients here
        good = Client(core, 0)
        if signed:
            good.mav.signing.secret_key = KEY
            good.mav.signing.link_id = 5
            good.mav.signing.timestamp = 3_000_000_000
            good.mav.signing.sign_outgoing = True
        wrong = Client(core, 0)
        wrong.mav.signing.secret_key = bytes(32)
        wrong.mav.signing.link_id = 5
        wrong.mav.signing.timestamp = 3_000_000_100
        wrong.mav.signing.sign_outgoing = True
        plain = Client(core, 0)
        stamp = 2105  # the flight's last tick is 421 (5 ms)
        a = _sp(good, stamp)
        bad_crc = bytearray(_sp(good, stamp))
        bad_crc[12] ^= 0xFF
        hb = good.pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        return [
            (0, bytes(bad_crc)),
            (0, a[:-3]),  # truncated
            (0, a + bytes(bad_crc)),  # a good setpoint, then a corrupt one
            (1, _sp(good, stamp) + hb + _sp(good, stamp, 0.7)),  # setpoint, other, setpoint
            (1, b"\x00\x01garbage" + _sp(good, stamp)),
            (0, a),  # a replay of an accepted signed frame (signing on: rejected)
            (0, _sp(wrong, stamp)),  # wrongly signed
            (1, _sp(plain, stamp)),  # unsigned
            (0, bytes([0xFD, 53, 0, 0, 1, 255, 190, 0x54, 0x12, 0x00]) + bytes(55)),  # id 4692
        ]

    fast = _flight("ardupilot", signed, tmp_path / "fast", hostile())
    with monkeypatch.context() as mp:
        _disable_fast_paths(mp)
        slow = _flight("ardupilot", signed, tmp_path / "slow", hostile())
    for key in ("replies", "pose", "counters", "tlogs", "plant"):
        assert fast[key] == slow[key], key
    c0 = fast["counters"][0]
    assert c0.get("rx_bad_crc", 0) >= 2 and c0.get("rx_truncated", 0) >= 1
    if signed:
        assert c0.get("rx_bad_signature", 0) >= 1 and fast["counters"][1].get("rx_unsigned", 0) >= 1
