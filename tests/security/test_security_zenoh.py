"""Zenoh security on 127.0.0.1: mutual TLS with certificates made inside the test (openssl CLI),
peers without a valid certificate refused, and the ACL that lets each agent publish only its own
keys. Every test has a negative control: the same attack succeeds without TLS / without ACL."""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from ports_testlib import free_base_port

zenoh = pytest.importorskip("zenoh")

from transports import StateMsg, encode, make_transport  # noqa: E402
from transports.zenoh_security import (  # noqa: E402
    TlsFiles,
    acl_config,
    agent_common_name,
    local_tls_config,
    make_local_pki,
)
from transports.zenoh_transport import (  # noqa: E402
    ZenohTransport,
    alive_key,
    local_peer_config,
    state_key,
)

pytestmark = [
    pytest.mark.timeout(40),
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI"),
]
REPO = Path(__file__).resolve().parents[2]
SWARM = f"sec{os.getpid()}"
FORGED_TICK = 777


def _wait(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)  # polling a condition with a deadline, not synchronising
    return bool(cond())


def meet(*ts) -> None:
    """Every transport has seen every other's liveliness token, as agents wait for in- and
    out-neighbours before their first tick: a subscriber declares its subscriptions before its
    token, so a publisher that has seen the token has seen the subscriptions too. The
    receiver's wait alone is not enough: a client's put then may go out before it knows of any
    subscriber (once with two CPU hogs: the state never arrived)."""
    for t in ts:
        others = {u.agent_id for u in ts} - {t.agent_id}
        assert t.wait_for_peers(others, 10.0) == others, (t.agent_id, others)


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[int, TlsFiles]:
    """The swarm CA and certificates of agents 0..2, made now (never stored in the repo)."""
    _, files = make_local_pki(tmp_path_factory.mktemp("pki"), SWARM, [0, 1, 2])
    return files


@pytest.fixture
def opened() -> Iterator[list]:
    """Closes every transport / session a test opens."""
    items: list = []
    yield items
    for x in reversed(items):
        x.close()


def st(agent: int, tick: int, x: float = 1.0) -> StateMsg:
    return StateMsg(agent, tick, tick * 0.005, x, 2.0, 0.3)


def _rogue(opened: list, connect: str, tls: dict | None = None):
    """A bare Zenoh peer (no listener) dialling ``connect``, optionally with TLS settings."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 200}')
    conf.insert_json5("transport/unicast/open_timeout", "1000")
    if tls is not None:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    s = zenoh.open(conf)
    opened.append(s)
    return s


# ----------------------------------------------------------------------------- config
def test_tls_config_key_names_are_the_wheels(pki):
    c = local_tls_config(SWARM, 1, 30000, [0, 1, 2], pki[1])
    assert json.loads(c.get_json("listen/endpoints")) == ["tls/127.0.0.1:30001"]
    assert json.loads(c.get_json("connect/endpoints")) == ["tls/127.0.0.1:30000"]
    assert json.loads(c.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(c.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(c.get_json("transport/link/tls/verify_name_on_connect")) is True
    assert json.loads(c.get_json("access_control/default_permission")) == "deny"
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    with pytest.raises(Exception, match="unknown key"):  # the wheel refuses unknown names
        c.insert_json5("transport/link/tls/enable_mtlz", "true")
    with pytest.raises(FileNotFoundError):
        local_tls_config(SWARM, 1, 30000, [0, 1], TlsFiles("/nope/ca", "/nope/c", "/nope/k"))


def test_example_tls_config_file_loads_with_placeholders_replaced(pki, tmp_path):
    text = (REPO / "configs" / "zenoh" / "tls-peer.json5").read_text()
    f = pki[2]
    for ph, real in (("CA_CERT", f.root_ca), ("AGENT_CERT", f.cert), ("AGENT_KEY", f.key)):
        assert f"/path/to/{ph}.pem" in text
        text = text.replace(f"/path/to/{ph}.pem", real)
    path = tmp_path / "tls-peer.json5"
    path.write_text(text)
    c = zenoh.Config.from_file(str(path))
    assert json.loads(c.get_json("transport/link/tls/enable_mtls")) is True
    cns = {
        s["id"]: s["cert_common_names"] for s in json.loads(c.get_json("access_control/subjects"))
    }
    assert cns == {f"agent-{j}": [f"swarm.agent-{j}"] for j in range(3)} | {
        "viewer": ["swarm.viewer"]
    }
    # the example's ACL is the one the code builds (tls-router.json5's too), as Zenoh reads both
    ref = zenoh.Config()
    ref.insert_json5("access_control", json.dumps(acl_config("swarm", range(3))))
    acl = json.loads(ref.get_json("access_control"))
    assert json.loads(c.get_json("access_control")) == acl
    router = zenoh.Config.from_file(str(REPO / "configs" / "zenoh" / "tls-router.json5"))
    assert json.loads(router.get_json("access_control")) == acl


# ----------------------------------------------------------------------------- (a) mTLS works
def test_two_agents_exchange_state_over_mutual_tls(pki, opened):
    base = free_base_port(2)
    t = {
        i: make_transport(
            "zenoh", swarm_id=SWARM, agent_id=i, in_neighbours={1 - i}, base_port=base,
            agent_ids=[0, 1], tls=pki[i],
        )
        for i in (0, 1)
    }  # fmt: skip
    opened.extend(t.values())
    assert t[0].wait_for_peers({1}, 10.0) == {1} and t[1].wait_for_peers({0}, 10.0) == {0}
    t[1].publish(st(1, 0))
    t[0].publish(st(0, 0))
    assert t[0].wait_for_tick(0, 5.0) == {1: st(1, 0)}
    assert t[1].wait_for_tick(0, 5.0) == {0: st(0, 0)}
    # the link really is TLS: nothing listens on plain tcp, and the peer is known
    zid = str(t[1].session.info.zid())
    assert zid in [str(z) for z in t[0].session.info.peers_zid()]


# ----------------------------------------------------------------------------- (b) no cert
ROGUES = ["plain_tcp", "tls_without_client_cert", "cert_from_another_ca"]


@pytest.mark.parametrize("rogue", ROGUES)
def test_peer_without_a_valid_certificate_cannot_inject_state(pki, opened, rogue, tmp_path):
    base = free_base_port(2)
    t = {
        i: ZenohTransport(SWARM, i, {1 - i}, local_tls_config(SWARM, i, base, [0, 1], pki[i]))
        for i in (0, 1)
    }
    opened.extend(t.values())
    meet(t[0], t[1])
    t[1].publish(st(1, 0))
    assert t[0].wait_for_tick(0, 5.0) == {1: st(1, 0)}  # positive control: TLS swarm works
    target = f"127.0.0.1:{base}"  # the victim's (agent 0's) TLS listener
    if rogue == "plain_tcp":
        s = _rogue(opened, f"tcp/{target}")
    elif rogue == "tls_without_client_cert":  # trusts the server, has no certificate of its own
        s = _rogue(opened, f"tls/{target}", {"root_ca_certificate": pki[0].root_ca})
    else:  # a certificate with agent 1's name, signed by another CA
        _, other = make_local_pki(tmp_path / "other", SWARM, [1])
        o = other[1]
        s = _rogue(opened, f"tls/{target}", {
            "root_ca_certificate": pki[0].root_ca,  # it even trusts the real CA
            "connect_certificate": o.cert, "connect_private_key": o.key,
            "verify_name_on_connect": False,
        })  # fmt: skip
    # the rogue impersonates agent 1: its token and a newer state on agent 1's key
    token = s.liveliness().declare_token(alive_key(SWARM, 5))  # kept: dropping undeclares
    for _ in range(3):
        s.put(state_key(SWARM, 1), encode(st(1, FORGED_TICK, 9.0)))
    # Zenoh refuses the handshake: the rogue never gets a session with the victim ...
    assert not _wait(lambda: list(s.info.peers_zid()), 1.5)
    rogue_zid = str(s.info.zid())
    assert rogue_zid not in [str(z) for z in t[0].session.info.peers_zid()]
    # ... so nothing reached the victim
    assert t[0].latest()[1].msg == st(1, 0) and 5 not in t[0].alive_agents()
    token.undeclare()


def test_negative_control_without_tls_the_same_rogue_injects_state(opened):
    base = free_base_port(2)
    t = {i: ZenohTransport(SWARM, i, {1 - i}, local_peer_config(SWARM, i, base, [0, 1]))
         for i in (0, 1)}  # fmt: skip
    opened.extend(t.values())
    assert t[0].wait_for_peers({1}, 10.0) == {1}
    s = _rogue(opened, f"tcp/127.0.0.1:{base}")
    assert _wait(lambda: list(s.info.peers_zid()), 5.0)  # a plain-tcp peer is accepted
    token = s.liveliness().declare_token(alive_key(SWARM, 5))

    def injected() -> bool:
        s.put(state_key(SWARM, 1), encode(st(1, FORGED_TICK, 9.0)))
        r = t[0].latest().get(1)
        return r is not None and r.msg.tick == FORGED_TICK

    assert _wait(injected, 5.0) and t[0].latest()[1].msg.x_m == 9.0
    assert _wait(lambda: 5 in t[0].alive_agents(), 5.0)
    token.undeclare()


# ----------------------------------------------------------------------------- (c) ACL
def _tls_mesh(pki, opened: list, base: int, ids: list[int], acl: bool) -> dict:
    """Agents ``ids`` as a mutual-TLS mesh on ``base + i`` (with or without the ACL), every
    one seeing every other alive."""
    t = {
        i: ZenohTransport(
            SWARM, i, set(ids) - {i}, local_tls_config(SWARM, i, base, ids, pki[i], acl=acl)
        )
        for i in ids
    }
    opened.extend(t.values())
    for i in ids:
        assert t[i].wait_for_peers(set(ids) - {i}, 10.0) == set(ids) - {i}
    return t


@pytest.mark.parametrize("acl", [True, False])
def test_acl_agent_may_publish_only_its_own_key(pki, opened, acl):
    """Agent 2 (a valid certificate) forges agent 1's state and a token of agent 5; with the
    ACL the victim (agent 0) drops both on ingress, agent 2's own state still arrives; without
    it (negative control) the forgeries get through."""
    base, ids = free_base_port(3), [0, 1, 2]
    t = _tls_mesh(pki, opened, base, ids, acl)
    t[1].publish(st(1, 0))
    attacker = t[2].session
    assert _wait(lambda: t[0].latest().get(1) is not None, 5.0)
    token = attacker.liveliness().declare_token(alive_key(SWARM, 5))  # kept: dropping undeclares
    for k in range(3):
        attacker.put(state_key(SWARM, 1), encode(st(1, FORGED_TICK + k, 9.0)))
        t[2].publish(st(2, k))  # its own key, after each forgery on the same link
    own = lambda: (r := t[0].latest().get(2)) is not None and r.msg.tick == 2  # noqa: E731
    assert _wait(own, 5.0) and t[0].latest()[2].msg == st(2, 2)  # own key: delivered
    if acl:
        assert t[0].latest()[1].msg == st(1, 0)  # the forgery never arrived
        assert 5 not in t[0].alive_agents()
        assert _wait(lambda: (r := t[1].latest().get(2)) is not None and r.msg.tick == 2, 5.0)
    else:
        assert _wait(lambda: t[0].latest()[1].msg.tick >= FORGED_TICK, 5.0)
        assert _wait(lambda: 5 in t[0].alive_agents(), 5.0)
    token.undeclare()


def test_common_names_are_per_swarm():
    assert agent_common_name("s1", 3) == "s1.agent-3" != agent_common_name("s2", 3)


# ----------------------------------------------------------------------------- (d) the viewer
@pytest.mark.parametrize("acl", [True, False])
def test_the_viewer_reads_every_agent_over_mtls_and_may_write_nothing(pki, opened, acl):
    """The live view joins a TLS swarm with its own certificate (CN <swarm>.viewer): it gets
    every agent's states and view reports (the agents' ACL lets agent j put its own view
    report), and its forged state of agent 1 and token of agent 5 never reach agent 0. Without
    the ACL (negative control) the same forgeries get through."""
    from swarm_ctl import config
    from swarm_ctl.view.live import ZenohFeed, agent_endpoints, viewer_config
    from swarm_ctl.view.model import ViewModel
    from transports.zenoh_security import viewer_tls_files, with_tls

    base, ids = free_base_port(3), [0, 1, 2]
    t = _tls_mesh(pki, opened, base, ids, acl)
    m = ViewModel.for_scenario(config.load(None))
    m.swarm_id = SWARM
    eps = agent_endpoints(base, 3, proto="tls")
    viewer = viewer_tls_files(Path(pki[0].root_ca).parent)
    feed = ZenohFeed(m, with_tls(viewer_config(endpoints=eps), viewer, "the agents"))
    opened.append(feed)

    def everyone_seen() -> bool:
        for i in ids:
            t[i].publish(st(i, 1, x=float(i)))
            t[i].put_aux("view", json.dumps({"t_s": 0.005, "missed": 10 + i, "hold": 0}).encode())
        return all(i in m.latest and m.missed_at(i)[0] == 10 + i for i in ids)

    assert _wait(everyone_seen, 15.0)  # states and view reports of all three, over mTLS
    assert [m.latest[i].x for i in ids] == [0.0, 1.0, 2.0] and m.dropped == 0
    s = feed._session
    token = s.liveliness().declare_token(alive_key(SWARM, 5))  # kept: dropping undeclares
    for k in range(3):
        s.put(state_key(SWARM, 1), encode(st(1, FORGED_TICK + k, 9.0)))
        t[1].publish(st(1, 2 + k))  # the real agent 1 goes on, after each forgery
    real = lambda: (r := t[0].latest().get(1)) is not None and r.msg.tick == 4  # noqa: E731
    if acl:
        assert _wait(real, 5.0) and t[0].latest()[1].msg == st(1, 4)
        assert not _wait(lambda: 5 in t[0].alive_agents(), 1.0)
    else:
        assert _wait(lambda: t[0].latest()[1].msg.tick >= FORGED_TICK, 5.0)
        assert _wait(lambda: 5 in t[0].alive_agents(), 5.0)
    token.undeclare()


def test_the_viewer_certificate_is_per_swarm_and_the_view_refuses_plain_endpoints(pki):
    from swarm_ctl.view.live import viewer_config
    from transports.zenoh_security import viewer_common_name, viewer_tls_files, with_tls

    assert viewer_common_name("s1") == "s1.viewer" != viewer_common_name("s2")
    files = viewer_tls_files(Path(pki[0].root_ca).parent)
    assert all(Path(p).is_file() for p in (files.root_ca, files.cert, files.key))
    with pytest.raises(ValueError, match=r"the agents: tcp/127\.0\.0\.1:1: with TLS every"):
        with_tls(viewer_config(endpoints=["tcp/127.0.0.1:1"]), files, "the agents")
