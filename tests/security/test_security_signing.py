"""MAVLink 2 signing below the socket: per-vehicle keys in the SITL, the key helper, rejected
and counted unsigned / wrongly signed commands and setpoints, the allow-unsigned pitfall."""

from __future__ import annotations

import hashlib
import hmac
import os
import tomllib

import pytest

from sitl_sim.config import ConfigError, SitlConfig, VehicleConfig, config_from_dict
from sitl_sim.core import SitlCore
from sitl_sim.mav import M, signing_timestamp_now
from swarm_common import keys

SECRET = bytes.fromhex("5a" * 16 + "c3" * 16)  # a test swarm secret (32 bytes)
FLEET = b"\x11" * 32  # the fleet (GCS) key of the tests
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
GUIDED = 4  # ArduCopter custom mode
VEL_YAWRATE = 1479  # type_mask: velocity + yaw rate


class Client:
    """A socket-free agent codec for vehicle ``index`` of a SitlCore, optionally signing."""

    def __init__(self, core: SitlCore, index: int, key: bytes | None, link_id: int = 0):
        self.core, self.index = core, index
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = signing_timestamp_now()

    def send(self, msg) -> list:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        out = []
        for f in self.core.handle(self.index, buf):
            out.extend(self.mav.parse_buffer(f) or [])
        return out

    def command(self, cmd: int, *p: float):
        p7 = [*p, *([0.0] * (7 - len(p)))]
        replies = self.send(M.MAVLink_command_long_message(self.index + 1, 1, cmd, 0, *p7))
        acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
        return acks[0].result if acks else None

    def setpoint(self, vx: float, yaw_rate: float = 0.0) -> list:
        return self.send(
            M.MAVLink_set_position_target_local_ned_message(
                self.core.stamp_ms, self.index + 1, 1, M.MAV_FRAME_BODY_NED, VEL_YAWRATE,
                0, 0, 0, vx, 0, 0, 0, 0, 0, 0, yaw_rate,
            )
        )  # fmt: skip


def per_vehicle_config(n: int = 3, **kw) -> SitlConfig:
    """n ArduPilot vehicles, vehicle i signed with keys.vehicle_key(SECRET, i + 1); GCS: FLEET."""
    vehicles = tuple(
        VehicleConfig(
            pose=(5.0 * i, 0.0, 0.0), signing_key=keys.vehicle_key(SECRET, i + 1), frame="unicycle"
        )
        for i in range(n)
    )
    kw.setdefault("signing_key", FLEET)
    kw.setdefault("gcs_enabled", True)
    kw.setdefault("clock", "lockstep")
    return SitlConfig(vehicles=vehicles, start_unix_s=1.7e9, **kw)


# ----------------------------------------------------------------------------- key helper
def test_vehicle_keys_are_hmac_sha256_of_the_secret_and_distinct():
    k2 = keys.vehicle_key(SECRET, 2)
    assert k2 == hmac.new(SECRET, b"vehicle-2", hashlib.sha256).digest() and len(k2) == 32
    fleet = keys.fleet_keys(SECRET, 5)
    assert fleet[1] == k2 and len(set(fleet)) == 5
    assert keys.gcs_key(SECRET) not in fleet
    assert keys.vehicle_key(b"\x00" * 32, 2) != k2  # another swarm, another key
    for bad in (0, 256, True, "2"):
        with pytest.raises(keys.SigningKeyError, match="sysid"):
            keys.vehicle_key(SECRET, bad)
    with pytest.raises(keys.SigningKeyError, match="at least 32"):
        keys.vehicle_key(b"short", 1)
    assert keys.fingerprint(k2) == hashlib.sha256(k2).hexdigest()[:8]


def test_key_files_load_and_errors_never_show_the_key(tmp_path):
    k1, k3 = keys.vehicle_key(SECRET, 1), keys.vehicle_key(SECRET, 3)
    good = tmp_path / "keys.txt"
    good.write_text(f"# swarm keys\n1 {k1.hex()}\n3 {k3.hex()}  # vehicle 3\ngcs {FLEET.hex()}\n")
    os.chmod(good, 0o600)
    assert keys.load_key_file(good) == {1: k1, 3: k3, "gcs": FLEET}
    secret = tmp_path / "secret.hex"
    secret.write_text(f"# the swarm secret\n{SECRET.hex()[:32]}\n{SECRET.hex()[32:]}\n")
    os.chmod(secret, 0o600)
    assert keys.load_secret(secret) == SECRET
    os.chmod(secret, 0o644)  # readable by others: refused, like ssh does
    with pytest.raises(keys.SigningKeyError, match="readable by group/others"):
        keys.load_secret(secret)
    assert keys.load_secret(secret, require_private=False) == SECRET
    typo = k1.hex()[:-1] + "g"  # one wrong digit: the message must not print the rest
    bad = tmp_path / "bad.txt"
    bad.write_text(f"1 {typo}\n")
    os.chmod(bad, 0o600)
    with pytest.raises(keys.SigningKeyError) as exc:
        keys.load_key_file(bad)
    assert "line 1" in str(exc.value) and k1.hex()[:16] not in str(exc.value)
    with pytest.raises(keys.SigningKeyError, match="31 bytes"):
        keys.parse_key(k1.hex()[:62])


# ----------------------------------------------------------------------------- config
def test_toml_per_vehicle_keys_fall_back_to_the_fleet_key_and_stay_out_of_repr():
    k2 = keys.vehicle_key(SECRET, 2)
    doc = tomllib.loads(
        f'[sitl]\ncount = 3\nsigning_key = "{FLEET.hex()}"\n'
        f'[[sitl.vehicle]]\n[[sitl.vehicle]]\nsigning_key = "{k2.hex()}"\n'
    )
    cfg = config_from_dict(doc)
    assert [v.signing_key for v in cfg.vehicles] == [None, k2, None]
    assert [v.api_signing_key(cfg.signing_key) for v in cfg.vehicles] == [FLEET, k2, FLEET]
    assert k2.hex() not in repr(cfg) and str(k2) not in repr(cfg)
    assert FLEET.hex() not in repr(cfg) and str(FLEET) not in repr(cfg)
    ext = cfg.with_overrides(count=5)  # a vehicle's own key is never copied to new vehicles
    assert [v.signing_key for v in ext.vehicles][3:] == [None, None]


def test_config_refuses_unsafe_signing_combinations_without_showing_keys():
    k1 = keys.vehicle_key(SECRET, 1)
    own = (VehicleConfig(signing_key=k1), VehicleConfig(pose=(5.0, 0.0, 0.0)))
    with pytest.raises(ConfigError, match="needed for the shared GCS link"):
        SitlConfig(vehicles=own[:1], gcs_enabled=True)
    with pytest.raises(ConfigError, match=r"vehicle\[1\].signing_key: missing"):
        SitlConfig(vehicles=own, gcs_enabled=False)  # vehicle 1 would fly unsigned
    SitlConfig(vehicles=own[:1], gcs_enabled=False)  # fine: every link signed
    with pytest.raises(ConfigError) as exc:
        SitlConfig(vehicles=(VehicleConfig(signing_key=k1[:31]),), gcs_enabled=False)
    assert "31 bytes (value not shown)" in str(exc.value) and repr(k1[:31]) not in str(exc.value)
    with pytest.raises(ConfigError, match=r"vehicle\[0\].signing_key: not hex"):
        config_from_dict(tomllib.loads('[[sitl.vehicle]]\nsigning_key = "zz"'))


# ----------------------------------------------------------------------------- the SITL
def test_vehicle_2_key_works_on_vehicle_2_and_not_on_vehicle_3():
    core = SitlCore(per_vehicle_config(3))
    k2, k3 = keys.vehicle_key(SECRET, 2), keys.vehicle_key(SECRET, 3)
    assert Client(core, 1, k2).command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    assert core.vehicles[1].mode == "GUIDED"
    # vehicle 2's key, and the fleet key, on vehicle 3: no ack, no effect, counted
    assert Client(core, 2, k2).command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) is None
    assert Client(core, 2, FLEET).command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) is None
    v3 = core.vehicles[2]
    assert v3.mode != "GUIDED" and v3.counters["rx_bad_signature"] == 2
    assert v3.counters["rx_messages"] == 0
    # the right key works on vehicle 3, and its replies are signed with that key
    c3 = Client(core, 2, k3)
    replies = c3.send(M.MAVLink_command_long_message(3, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED,
                                                     0, 0, 0, 0, 0))  # fmt: skip
    assert [r.get_type() for r in replies] == ["COMMAND_ACK"] and replies[0].get_signed()
    assert v3.mode == "GUIDED"


def _airborne_guided(core: SitlCore, index: int, key: bytes) -> Client:
    c = Client(core, index, key)
    assert c.command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    assert c.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_ACCEPTED
    v = core.vehicles[index]
    for _ in range(10_000):
        if not v.takeoff_active:
            return c
        core.telemetry()
        core.advance()
    raise AssertionError("takeoff never finished")


@pytest.mark.parametrize("attacker", ["unsigned", "wrong_key"])
def test_attacker_commands_and_setpoints_are_rejected_and_counted(attacker):
    core = SitlCore(per_vehicle_config(3))
    me = 1
    good = _airborne_guided(core, me, keys.vehicle_key(SECRET, me + 1))
    v = core.vehicles[me]
    bad_key = None if attacker == "unsigned" else keys.vehicle_key(SECRET, me + 2)
    bad = Client(core, me, bad_key, link_id=7)
    counter = "rx_unsigned" if attacker == "unsigned" else "rx_bad_signature"
    before = dict(v.counters)
    results = [
        bad.command(ARM, 0, 21196),  # forced disarm
        bad.command(M.MAV_CMD_DO_SET_MODE, 1, 9),  # LAND
        bad.command(M.MAV_CMD_NAV_LAND),
    ]
    bad.setpoint(3.0, 1.0)
    assert results == [None, None, None]
    assert v.armed and v.mode == "GUIDED" and v.sp is None and not v.vel_ctrl
    assert v.counters[counter] - before.get(counter, 0) == 4
    assert v.counters["rx_messages"] == before["rx_messages"]  # nothing reached a handler
    # the owner's setpoint still flies the vehicle
    good.setpoint(1.0, 0.0)
    assert v.sp is not None and v.vel_ctrl


def test_negative_control_without_signing_the_attacker_disarms_the_vehicle():
    cfg = SitlConfig.fleet(3, gcs_enabled=True, start_unix_s=1.7e9, clock="lockstep")
    core = SitlCore(cfg)
    _airborne_guided(core, 1, None)
    assert Client(core, 1, None, link_id=7).command(ARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
    assert not core.vehicles[1].armed


def test_allow_unsigned_callback_pitfall_forged_frames_of_allowed_types_rejected():
    """pymavlink consults the allow-unsigned callback for wrongly signed frames too."""
    cfg = per_vehicle_config(3, signing_allow_unsigned=("COMMAND_LONG", "RADIO_STATUS"))
    core = SitlCore(cfg)
    v = core.vehicles[2]
    forged = Client(core, 2, keys.vehicle_key(SECRET, 2))  # vehicle 2's key on vehicle 3
    assert forged.command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) is None
    assert v.counters["rx_bad_signature"] == 1 and v.mode != "GUIDED"
    # a genuinely unsigned COMMAND_LONG is allowed by this configuration ...
    unsigned = Client(core, 2, None)
    assert unsigned.command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    # ... and is not "authenticated": it may not move the link's peer address
    assert v.channels["api"].last_authenticated == 0
    Client(core, 2, keys.vehicle_key(SECRET, 3)).command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    assert v.channels["api"].last_authenticated == 1
    # premise: a bare pymavlink parser with the same callback DOES accept the forged frame
    raw = M.MAVLink(None, srcSystem=3, srcComponent=1)
    raw.robust_parsing = True
    raw.signing.secret_key = keys.vehicle_key(SECRET, 3)
    raw.signing.timestamp = signing_timestamp_now()
    allowed = {M.MAVLINK_MSG_ID_COMMAND_LONG}
    raw.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
    sender = Client(core, 2, keys.vehicle_key(SECRET, 2), link_id=9)
    frame = M.MAVLink_command_long_message(3, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(sender.mav)
    got = raw.parse_buffer(frame) or []
    assert [m.get_type() for m in got] == ["COMMAND_LONG"] and not got[0].get_signed()


def test_gcs_link_keeps_the_fleet_key():
    core = SitlCore(per_vehicle_config(3))
    g = M.MAVLink(None, srcSystem=255, srcComponent=190)
    g.signing.secret_key, g.signing.sign_outgoing = FLEET, True
    g.signing.timestamp = signing_timestamp_now()
    frame = M.MAVLink_command_long_message(3, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED,
                                           0, 0, 0, 0, 0).pack(g)  # fmt: skip
    assert core.handle_gcs(frame) and core.vehicles[2].mode == "GUIDED"
    v_key = M.MAVLink(None, srcSystem=255, srcComponent=190)
    v_key.signing.secret_key, v_key.signing.sign_outgoing = keys.vehicle_key(SECRET, 2), True
    v_key.signing.timestamp = signing_timestamp_now()
    frame = M.MAVLink_command_long_message(2, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(v_key)
    assert core.handle_gcs(frame) == [] and core.counters["gcs_rx_bad_signature"] == 1


def _signed_codec(key: bytes, sysid: int = 245, ts: int | None = None):
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=191)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.timestamp = signing_timestamp_now() if ts is None else ts
    return mav


@pytest.mark.parametrize("hardened", [False, True])
def test_forged_far_future_timestamp_locks_out_the_owner_unless_hardened(hardened):
    """pymavlink stores the stream timestamp before checking the signature (a one-frame DoS)."""
    k1 = keys.vehicle_key(SECRET, 1)
    rx = M.MAVLink(None, srcSystem=1, srcComponent=1)
    rx.robust_parsing = True
    rx.signing.secret_key = k1
    rx.signing.timestamp = signing_timestamp_now()
    if hardened:
        assert keys.harden_signing(keys.harden_signing(rx)) is rx  # idempotent
    owner = _signed_codec(k1)
    forger = _signed_codec(b"\x66" * 32, ts=(1 << 48) - 2)  # same stream key, wrong key
    hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    assert [m.get_type() for m in rx.parse_buffer(hb.pack(owner)) or []] == ["HEARTBEAT"]
    assert [m.get_type() for m in rx.parse_buffer(hb.pack(forger)) or []] == ["BAD_DATA"]
    got = [m.get_type() for m in rx.parse_buffer(hb.pack(owner)) or []]
    assert got == (["HEARTBEAT"] if hardened else ["BAD_DATA"])


def test_sitl_channels_are_hardened_against_the_timestamp_lockout():
    core = SitlCore(per_vehicle_config(1, signing_key=None, gcs_enabled=False))
    owner = Client(core, 0, keys.vehicle_key(SECRET, 1))
    assert owner.command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    forger = Client(core, 0, keys.vehicle_key(SECRET, 2))
    forger.mav.signing.timestamp = (1 << 48) - 2
    forger.mav.srcSystem, forger.mav.srcComponent = owner.mav.srcSystem, owner.mav.srcComponent
    assert forger.command(ARM, 1) is None
    assert owner.command(ARM, 1) == M.MAV_RESULT_ACCEPTED and core.vehicles[0].armed
