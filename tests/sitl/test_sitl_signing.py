"""MAVLink 2 signing: signed commands accepted; unsigned, wrongly signed, replayed rejected."""

from __future__ import annotations

from sitl_testlib import Client, lockstep_config

from sitl_sim.core import SitlCore
from sitl_sim.mav import M, signing_timestamp_now

KEY = bytes(range(32))
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def _signed_client(core, key=KEY, link_id=3):
    c = Client(core)
    c.mav.signing.secret_key = key
    c.mav.signing.sign_outgoing = True
    c.mav.signing.link_id = link_id
    c.mav.signing.timestamp = signing_timestamp_now()
    return c


def test_signed_command_accepted_and_replies_signed():
    core = SitlCore(lockstep_config(1, signing_key=KEY))
    c = _signed_client(core)
    res, replies = c.command(ARM, 1)
    assert res == M.MAV_RESULT_ACCEPTED and core.vehicles[0].armed
    assert replies[0].get_signed()  # the client verified the vehicle's signature


def test_unsigned_and_wrong_key_rejected_and_counted():
    core = SitlCore(lockstep_config(1, signing_key=KEY))
    assert Client(core).command(ARM, 1)[0] is None
    assert _signed_client(core, key=b"\x01" * 32).command(ARM, 1)[0] is None
    cnt = core.vehicles[0].counters
    assert cnt["rx_unsigned"] == 1 and cnt["rx_bad_signature"] == 1
    assert not core.vehicles[0].armed


def test_wrongly_signed_frame_of_allowed_unsigned_type_rejected():
    """pymavlink's allow-unsigned callback also passes badly signed frames of allowed types."""
    core = SitlCore(lockstep_config(1, signing_key=KEY, signing_allow_unsigned=("COMMAND_LONG",)))
    res, _ = Client(core).command(ARM, 1)  # genuinely unsigned: allowed by configuration
    assert res == M.MAV_RESULT_ACCEPTED
    core.vehicles[0].armed = False
    forged = _signed_client(core, key=b"\x02" * 32)
    assert forged.command(ARM, 1)[0] is None
    assert core.vehicles[0].counters["rx_bad_signature"] == 1 and not core.vehicles[0].armed


def test_replayed_signed_frame_rejected():
    core = SitlCore(lockstep_config(1, signing_key=KEY))
    c = _signed_client(core)
    frame = c.pack(M.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert c.decode(core.handle(0, frame))[0].result == M.MAV_RESULT_ACCEPTED
    assert core.handle(0, frame) == []
    assert core.vehicles[0].counters["rx_bad_signature"] == 1


def test_signed_setpoints_on_gcs_link():
    core = SitlCore(lockstep_config(2, signing_key=KEY))
    g = _signed_client(core)
    g.link = "gcs"
    g.target = 2
    assert g.command(M.MAV_CMD_DO_SET_MODE, 1, 4)[0] == M.MAV_RESULT_ACCEPTED
    unsigned = Client(core, link="gcs")
    unsigned.target = 2
    assert unsigned.command(M.MAV_CMD_DO_SET_MODE, 1, 5)[0] is None
    assert core.counters["gcs_rx_unsigned"] == 1 and core.vehicles[1].mode == "GUIDED"


def test_setup_signing_turns_signing_on_and_off_on_the_link():
    """SETUP_SIGNING (what MAVProxy's `signing setup` and QGC send) keys the vehicle's link:
    afterwards unsigned commands are dropped and signed ones answered signed; the all-zero key
    (sent signed) turns signing off again. The shared GCS link keeps its configured key."""
    core = SitlCore(lockstep_config(1))
    v = core.vehicles[0]
    plain = Client(core)
    ts = signing_timestamp_now()
    assert plain.send(M.MAVLink_setup_signing_message(1, 1, list(KEY), ts)) == []
    assert v.counters["setup_signing"] == 1
    assert plain.command(ARM, 1)[0] is None and v.counters["rx_unsigned"] == 1
    signed = _signed_client(core)
    res, replies = signed.command(ARM, 1)
    assert res == M.MAV_RESULT_ACCEPTED and replies[0].get_signed() and v.armed
    # an unsigned SETUP_SIGNING cannot take the link over (it never reaches the handler)
    plain.send(M.MAVLink_setup_signing_message(1, 1, [7] * 32, ts))
    assert v.counters["rx_unsigned"] == 2 and v.channels["api"].signing
    signed.send(M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))
    assert not v.channels["api"].signing
    assert plain.command(ARM, 0)[0] == M.MAV_RESULT_ACCEPTED  # unsigned works again
    gcs = Client(core, link="gcs")
    gcs.send(M.MAVLink_setup_signing_message(1, 1, list(KEY), ts))
    assert v.counters["setup_signing_refused"] == 1 and not v.channels["gcs"].signing
