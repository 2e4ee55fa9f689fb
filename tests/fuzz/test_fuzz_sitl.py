"""MAVLink fuzzing of the SITL below the socket (``SitlCore.handle`` / ``handle_gcs``).

A lock-step velocity-control flight (one vehicle, both personalities) is flown twice with the
same commands: once clean, once with 50 hostile datagrams interleaved with every tick, before
and after the tick's legitimate setpoint (100,000 in all). The hostile mix: random bytes;
truncated, bit-flipped and bad-CRC copies of valid frames of many types (each would land,
arm, change mode, set wind or fly the vehicle if delivered intact); MAVLink 2 frames with ids
the dialect lacks; valid frames with NaN/±inf fields, unknown frames/masks, unknown command
ids and non-finite command parameters, bad parameters; valid frames for other system ids on
the API and on the GCS link; replays of earlier setpoint frames and duplicates of the
current one; and a flood of stale-stamped setpoints at 10x the control rate.

Asserted: no exception; for every datagram the counters change exactly as its kind implies
(exact per frame: truncated, bad CRC, unknown id, wrong target, non-finite, bad enum, stale,
refused command with the personality's COMMAND_ACK result) or, for random bytes and bit flips
where the parser's resynchronisation makes the count data-dependent, at least one drop counter
moves and no message is acted upon; the counters of the two runs differ by exactly the
per-datagram deltas summed (nothing else moved); and the plant trajectory, mode, arming,
altitude and command of every tick are bit-identical to the clean run.
"""

from __future__ import annotations

import math
import random
import time
from collections import Counter

import pytest
from fuzz_testlib import (
    HUGE,
    NONFINITE,
    VEL_YAWRATE,
    Packer,
    bad_crc,
    base_messages,
    bit_flipped,
    random_bytes,
    truncated,
    unknown_id_frame,
)
from sitl_testlib import Client, ardupilot_airborne, lockstep_config, px4_offboard

from sitl_sim.core import SitlCore
from sitl_sim.mav import M

pytestmark = pytest.mark.timeout(60)

TICKS = 2000
SEED = 20240611
ACC = M.MAV_RESULT_ACCEPTED
FAILED, DENIED = M.MAV_RESULT_FAILED, M.MAV_RESULT_DENIED
TEMP, UNSUP = M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_UNSUPPORTED
HANDLED_COMMANDS = {400, 176, 22, 21, 20, 511, 510, 512, 520, 410}
# counters that record a dropped or refused input (the rest count normal traffic)
DROP_KEYS = frozenset(
    {
        "rx_truncated",
        "rx_bad_crc",
        "rx_malformed",
        "rx_unknown_id",
        "rx_unsigned",
        "rx_bad_signature",
        "rx_wrong_target",
        "rx_ignored",
        "rx_handler_error",
        "sp_bad_frame",
        "sp_unsupported_mask",
        "sp_nonfinite",
        "sp_late_stale",
        "param_unknown",
        "param_rejected",
        "stream_unknown",
        "commands_refused",
        "core.gcs_rx_truncated",
        "core.gcs_rx_bad_crc",
        "core.gcs_rx_malformed",
        "core.gcs_rx_unknown_id",
        "core.gcs_rx_wrong_target",
    }
)
# per tick: kind -> datagrams (sum 50); "flood" is split before / after the tick's answer
MIX = {
    "flood": 10,
    "replay": 1,
    "duplicate": 1,
    "random": 6,
    "truncated": 5,
    "bad_crc": 5,
    "bit_flip": 5,
    "unknown_id": 3,
    "other_target": 4,
    "gcs": 4,
    "nonfinite": 2,
    "bad_enum": 2,
    "bad_command": 1,
    "bad_param": 1,
}
PER_TICK = sum(MIX.values())


def _command(k: int) -> tuple[float, float]:
    return 1.0 + 0.5 * math.sin(0.01 * k), 0.3 * math.cos(0.007 * k) - 0.05


def _snap(core: SitlCore) -> dict[str, int]:
    d = dict(core.vehicles[0].counters)
    for k, n in core.counters.items():
        d["core." + k] = n
    return d


def _delta(a: dict, b: dict) -> Counter:
    return Counter({k: n - a.get(k, 0) for k, n in b.items() if n != a.get(k, 0)})


class Hostile:
    """Generates and delivers the hostile datagrams of one tick, checking each one's effect."""

    def __init__(self, core: SitlCore, legit: Client, personality: str) -> None:
        self.core = core
        self.legit = legit
        self.px4 = personality == "px4"
        self.rng = random.Random(SEED)
        self.packer = Packer(66, 1)
        self.decoder = M.MAVLink(None, 66, 1)
        self.pool = [self.packer.pack(m) for m in base_messages(1)]
        self.history: list[bytes] = []  # the legitimate setpoint frames, in order
        self.sent = Counter()  # datagrams by kind
        self.expected = Counter()  # the sum of exact per-datagram deltas
        self.observed = Counter()  # the sum of all per-datagram deltas
        self.acks = Counter()

    # -- delivery --------------------------------------------------------------------------
    def deliver(self, kind: str, data: bytes, link: str, expect: Counter | None, ack=None):
        core = self.core
        before = _snap(core)
        replies = core.handle_gcs(data) if link == "gcs" else core.handle(0, data, link)
        d = _delta(before, _snap(core))
        self.sent[kind] += 1
        self.observed.update(d)
        if expect is None:  # random bytes, bit flips: the parser's resync decides the count
            assert any(d[k] > 0 for k in DROP_KEYS), (kind, data.hex(), d)
            assert d["sp_accepted"] == 0 and d["commands"] == 0, (kind, data.hex(), d)
        else:
            assert d == expect, (kind, data.hex(), dict(d), dict(expect))
            self.expected.update(expect)
        if ack is not None:
            msgs = [m for r in replies for m in (self.decoder.parse_buffer(r) or [])]
            msgs = [m for m in msgs if m.get_type() != "STATUSTEXT"]  # a refusal's reason
            assert [(m.get_type(), m.result) for m in msgs] == [("COMMAND_ACK", ack)], msgs
            self.acks[ack] += 1

    # -- one tick ----------------------------------------------------------------------------
    def tick(self, phase: str) -> None:
        rng = self.rng
        if phase == "before":
            kinds = ["flood"] * (MIX["flood"] // 2)
        else:
            kinds = ["flood"] * (MIX["flood"] - MIX["flood"] // 2)
            for kind, n in MIX.items():
                if kind != "flood":
                    kinds.extend([kind] * n)
            rng.shuffle(kinds)
        for kind in kinds:
            getattr(self, "_" + kind)(phase)

    def _sp(self, stamp, vx=0.0, vy=0.0, vz=0.0, yaw_rate=0.0, frame=8, mask=VEL_YAWRATE, tgt=1):
        return M.MAVLink_set_position_target_local_ned_message(
            stamp & 0xFFFFFFFF, tgt, 1, frame, mask, 0, 0, 0, vx, vy, vz, 0, 0, 0, 0, yaw_rate
        )

    def _flood(self, phase):
        core, rng = self.core, self.rng
        stamp = core.stamp_ms - 5 * rng.randrange(1, 200) if core.stamp_ms > 1000 else 0
        if rng.random() < 0.2:
            stamp = core.stamp_ms + 5 * rng.randrange(1, 100)  # from the future: not this tick
        sp = self._sp(stamp, rng.uniform(-3, 3), 0.0, rng.uniform(-1, 1), rng.uniform(-1, 1))
        if phase == "before":  # updates the command, is overridden by the answer
            expect = Counter(rx_messages=1, sp_accepted=1, sp_stale_stamp=1)
        else:
            expect = Counter(rx_messages=1, sp_late_stale=1)
        self.deliver("flood", self.packer.pack(sp), "api", expect)

    def _replay(self, phase):
        old = self.history[self.rng.randrange(max(len(self.history) - 1, 1))]
        if old == self.history[-1]:
            return self._duplicate(phase)
        self.deliver("replay", old, "api", Counter(rx_messages=1, sp_late_stale=1))

    def _duplicate(self, phase):  # the current answer again: same values, no effect, no drop
        self.deliver("duplicate", self.history[-1], "api", Counter(rx_messages=1, sp_accepted=1))

    def _random(self, phase):
        data = random_bytes(self.rng)
        while data[0] in (0xFD, 0xFE) and len(data) < 12:
            data = random_bytes(self.rng)
        self.deliver("random", data, "api", None)

    def _truncated(self, phase):
        f = truncated(self.rng, self.rng.choice(self.pool))
        self.deliver("truncated", f, "api", Counter(rx_truncated=1))

    def _bad_crc(self, phase):
        f = bad_crc(self.rng, self.rng.choice(self.pool))
        self.deliver("bad_crc", f, "api", Counter(rx_bad_crc=1))

    def _bit_flip(self, phase):
        self.deliver("bit_flip", bit_flipped(self.rng, self.rng.choice(self.pool)), "api", None)

    def _unknown_id(self, phase):
        f = unknown_id_frame(self.rng, 66, 1, self.rng.randrange(256))
        self.deliver("unknown_id", f, "api", Counter(rx_unknown_id=1))

    def _other_target(self, phase):
        rng = self.rng
        if rng.random() < 0.8:
            t = rng.randrange(2, 256)
            msgs = [m for m in base_messages(t) if getattr(m, "target_system", None) == t]
        else:  # our sysid, another component
            msgs = [m for m in base_messages(1) if getattr(m, "target_component", None) == 1]
            msg = rng.choice(msgs)
            msg.target_component = rng.randrange(2, 256)
            msgs = [msg]
        f = self.packer.pack(rng.choice(msgs))
        self.deliver("other_target", f, "api", Counter(rx_messages=1, rx_wrong_target=1))

    def _gcs(self, phase):
        rng = self.rng
        r = rng.random()
        if r < 0.5:  # a valid frame for a system the SITL does not have
            t = rng.randrange(2, 256)
            msgs = [m for m in base_messages(t) if getattr(m, "target_system", None) == t]
            f = self.packer.pack(rng.choice(msgs))
            self.deliver("gcs", f, "gcs", Counter({"core.gcs_rx_wrong_target": 1}))
        elif r < 0.7:
            f = truncated(rng, rng.choice(self.pool))
            self.deliver("gcs", f, "gcs", Counter({"core.gcs_rx_truncated": 1}))
        elif r < 0.85:
            f = bad_crc(rng, rng.choice(self.pool))
            self.deliver("gcs", f, "gcs", Counter({"core.gcs_rx_bad_crc": 1}))
        else:  # routed to the vehicle (target 1 or broadcast 0), dropped there
            sp = self._sp(self.core.stamp_ms, rng.choice(NONFINITE), tgt=rng.choice((0, 1)))
            self.deliver("gcs", self.packer.pack(sp), "gcs", Counter(rx_messages=1, sp_nonfinite=1))

    def _nonfinite(self, phase):
        rng = self.rng
        vals = [rng.uniform(-2, 2) for _ in range(4)]
        vals[rng.randrange(4)] = rng.choice(NONFINITE)
        sp = self._sp(self.core.stamp_ms, *vals)  # stamped for this tick, yet never an answer
        self.deliver(
            "nonfinite", self.packer.pack(sp), "api", Counter(rx_messages=1, sp_nonfinite=1)
        )

    def _bad_enum(self, phase):
        rng, core = self.rng, self.core
        frames = core.vehicles[0].p.velocity_frames
        if rng.random() < 0.5:
            frame = rng.choice([f for f in range(256) if f not in frames])
            sp = self._sp(core.stamp_ms, rng.choice(HUGE), frame=frame)
            expect = Counter(rx_messages=1, sp_bad_frame=1)
        else:
            mask = rng.choice([0, 0xFFFF, 0b110111111000, VEL_YAWRATE & ~1024, VEL_YAWRATE & ~7])
            sp = self._sp(core.stamp_ms, rng.choice(HUGE), mask=mask)
            expect = Counter(rx_messages=1, sp_unsupported_mask=1)
        self.deliver("bad_enum", self.packer.pack(sp), "api", expect)

    def _bad_command(self, phase):
        rng, px4 = self.rng, self.px4
        bad = rng.choice((*NONFINITE, *HUGE, 2.0, -1.0, 99.0))  # not 0 / 1, no mode
        bad_id = rng.choice((*NONFINITE, *HUGE, -1.0, 99999.0))  # no message id
        bad_mode = rng.choice((*NONFINITE, *HUGE, -1.0, 99.0))  # no mode of either autopilot
        nonflag = rng.choice((*NONFINITE, 0.0, 2.0))  # DO_SET_MODE param1 without bit 0
        refuse = TEMP if px4 else FAILED
        choices = [
            (400, (bad,), DENIED if px4 else UNSUP),  # ARM_DISARM param1 not 0 / 1
            (400, (0.0, bad), refuse),  # disarm in the air, param2 not the force magic
            (176, (nonflag, 4.0), DENIED),  # DO_SET_MODE without the custom-mode flag
            (176, (129.0, bad_mode, bad_mode), refuse),  # no such mode
            (511, (bad_id, 1000.0), FAILED),  # SET_MESSAGE_INTERVAL of no message
            (511, (32.0, rng.choice(NONFINITE)), FAILED),  # ... with a non-finite interval
            (510, (bad_id,), FAILED),  # GET_MESSAGE_INTERVAL
            (512, (bad_id,), FAILED),  # REQUEST_MESSAGE
        ]
        if not px4:
            choices.append((22, (0, 0, 0, 0, 0, 0, rng.choice((5.0, bad))), FAILED))  # in the air
        if rng.random() < 0.3:
            cmd = rng.randrange(65536)
            while cmd in HANDLED_COMMANDS:
                cmd = rng.randrange(65536)
            cmd, params, ack = cmd, [rng.choice((*NONFINITE, *HUGE, 0.0))] * 7, UNSUP
        else:
            cmd, params, ack = rng.choice(choices)
        p = [*params, *([0.0] * (7 - len(params)))]
        if rng.random() < 0.5:
            msg = M.MAVLink_command_long_message(1, 1, cmd, 0, *p)
        else:
            x, y = (int(v) if math.isfinite(v) and abs(v) < 2**31 else 0 for v in p[4:6])
            msg = M.MAVLink_command_int_message(1, 1, 1, cmd, 0, 0, *p[:4], x, y, p[6])
        expect = Counter(rx_messages=1, commands=1, commands_refused=1)
        self.deliver("bad_command", self.packer.pack(msg), "api", expect, ack=ack)

    def _bad_param(self, phase):
        rng = self.rng
        r = rng.random()
        if r < 0.3:
            msg = M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", rng.choice(NONFINITE), 9)
            expect = Counter(rx_messages=1, param_unknown=1)
        elif r < 0.5:
            msg = M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9)
            expect = Counter(rx_messages=1, param_unknown=1)
        elif r < 0.7:
            msg = M.MAVLink_param_set_message(1, 1, b"SIM_WIND_TYPE", rng.choice((99.0, 1e30)), 9)
            expect = Counter(rx_messages=1, param_rejected=1)  # echoed with the old value
        elif r < 0.85:
            # an index past the vehicle's table (ArduCopter's and PX4's are ~1,000 long)
            first = len(self.core.vehicles[0].param_names)
            msg = M.MAVLink_param_request_read_message(1, 1, b"", rng.randrange(first, 30000))
            expect = Counter(rx_messages=1, param_unknown=1)
        else:
            msg = M.MAVLink_request_data_stream_message(1, 1, rng.randrange(13, 256), 50, 1)
            expect = Counter(rx_messages=1, **{"rx_ignored" if self.px4 else "stream_unknown": 1})
        self.deliver("bad_param", self.packer.pack(msg), "api", expect)


def _fly(personality: str, fuzz: bool):
    core = SitlCore(lockstep_config(1, personality, gcs_enabled=True))
    legit = (ardupilot_airborne if personality == "ardupilot" else px4_offboard)(core)
    hostile = Hostile(core, legit, personality) if fuzz else None
    veh = core.vehicles[0]
    traj = []
    for k in range(TICKS):
        core.telemetry()
        if hostile:
            hostile.tick("before")
        v, w = _command(k)
        frame = legit.pack(
            M.MAVLink_set_position_target_local_ned_message(
                core.stamp_ms, 1, 1, 8, VEL_YAWRATE, 0, 0, 0, v, 0, 0, 0, 0, 0, 0, -w
            )
        )
        legit.send_raw(frame)
        assert core.released(), k
        if hostile:
            hostile.history.append(frame)
            hostile.tick("after")
        core.advance()
        traj.append(
            (
                core.state.pose.tobytes(),
                core.state.vel.tobytes(),
                veh.mode,
                veh.armed,
                veh.alt_m,
                veh.cmd,
                veh.cmd_climb,
            )
        )
    return core, traj, hostile


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_sitl_survives_100k_hostile_frames_and_flies_unchanged(personality):
    t0 = time.perf_counter()
    clean, ref, _ = _fly(personality, fuzz=False)
    core, traj, h = _fly(personality, fuzz=True)
    wall = time.perf_counter() - t0
    total = sum(h.sent.values())
    print(
        f"\n{personality}: {total} hostile datagrams in {wall:.1f} s; by kind {dict(h.sent)}"
        f"\ncounter deltas {dict(sorted(h.observed.items()))}\nacks {dict(h.acks)}"
    )
    assert total >= 100_000
    assert all(h.sent[k] >= TICKS * n for k, n in MIX.items() if k not in ("replay", "duplicate"))
    assert h.sent["replay"] + h.sent["duplicate"] == 2 * TICKS
    # the premise: the vehicle flew under velocity control the whole time, and moved
    assert ref[0][0] != ref[-1][0] and core.vehicles[0].velocity_controlled
    # the flight is unchanged, tick by tick, bit for bit
    assert traj == ref
    # nothing but the per-datagram effects moved: the two runs' counters differ by exactly
    # the observed deltas (no lock-step timeout, failsafe or handler error crept in)
    assert _delta(_snap(clean), _snap(core)) == +h.observed
    assert h.observed["rx_handler_error"] == 0
    assert h.observed["core.lockstep_timeouts"] == 0
    # every exact kind was accounted exactly
    for key in ("rx_truncated", "rx_bad_crc", "rx_unknown_id", "sp_late_stale", "sp_nonfinite"):
        assert h.expected[key] > 0
