"""Mutual TLS + the swarm ACL through a Zenoh router (the star fabric), with real sessions on
127.0.0.1: clients without a valid certificate get nothing through the router, a valid
certificate of a non-member neither; an agent may publish only its own keys. Each refusal
has its positive or negative control."""

from __future__ import annotations

import json
import shutil
import threading
from collections.abc import Iterator

import pytest

zenoh = pytest.importorskip("zenoh")

from ports_testlib import free_base_port  # noqa: E402
from test_security_zenoh import SWARM, _rogue, _wait, meet, st  # noqa: E402

from transports import decode, encode  # noqa: E402
from transports import router as rt  # noqa: E402
from transports.zenoh_security import (  # noqa: E402
    client_tls_config,
    make_local_pki,
    router_tls_files,
)
from transports.zenoh_transport import ZenohTransport, alive_key, state_key  # noqa: E402

pytestmark = [
    pytest.mark.timeout(40),
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI"),
]
MEMBERS = [0, 1, 2]  # the swarm (and its ACL); agent 3 has a certificate of the same CA


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    _, files = make_local_pki(d, SWARM, [*MEMBERS, 3])
    return d, files


@pytest.fixture
def opened() -> Iterator[list]:
    items: list = []
    yield items
    for x in reversed(items):
        x.close()


def start_router(pki, opened: list, acl: bool = True) -> str:
    """A TLS router (transports.router.run) on a free port in a thread; its endpoint."""
    ep = f"tls/127.0.0.1:{free_base_port(1)}"
    d = rt.router_dict([ep], swarm_id=SWARM, agent_ids=MEMBERS, tls=router_tls_files(pki[0]),
                       acl=acl)  # fmt: skip
    stop = threading.Event()
    th = threading.Thread(target=rt.run, args=(zenoh.Config.from_json5(json.dumps(d)), stop))
    th.start()

    class Stopper:
        def close(self) -> None:
            stop.set()
            th.join(10.0)

    opened.append(Stopper())
    return ep


def client(pki, opened: list, ep: str, i: int, in_nb) -> ZenohTransport:
    t = ZenohTransport(SWARM, i, in_nb, client_tls_config([ep], pki[1][i]))
    opened.append(t)
    return t


def test_agents_exchange_state_through_the_tls_router(pki, opened):
    ep = start_router(pki, opened)
    a, b = client(pki, opened, ep, 0, []), client(pki, opened, ep, 1, [0])
    meet(a, b)  # liveliness through the router
    a.publish(st(0, 0))
    assert b.wait_for_tick(0, 5.0) == {0: st(0, 0)}
    # one link each, to the router (a client has no peers)
    assert len(list(b.session.info.routers_zid())) == 1 and not list(b.session.info.peers_zid())


def test_client_refuses_a_plain_tcp_router_endpoint(pki):
    with pytest.raises(ValueError, match="every endpoint must be tls/"):
        client_tls_config(["tcp/127.0.0.1:7447"], pki[1][0])


ROGUES = ["plain_tcp", "tls_without_client_cert", "cert_from_another_ca"]


@pytest.mark.parametrize("rogue", ROGUES)
def test_client_without_a_valid_certificate_gets_nothing_through(pki, opened, rogue, tmp_path):
    ep = start_router(pki, opened)
    a, b = client(pki, opened, ep, 0, []), client(pki, opened, ep, 1, [0])
    meet(a, b)
    a.publish(st(0, 0))
    assert b.wait_for_tick(0, 5.0) == {0: st(0, 0)}  # positive control: the swarm works
    target = ep.removeprefix("tls/")
    if rogue == "plain_tcp":
        s = _rogue(opened, f"tcp/{target}")
    elif rogue == "tls_without_client_cert":
        s = _rogue(opened, ep, {"root_ca_certificate": pki[1][0].root_ca})
    else:  # agent 0's name, another CA's signature
        _, other = make_local_pki(tmp_path / "other", SWARM, [0])
        s = _rogue(opened, ep, {"root_ca_certificate": pki[1][0].root_ca,
                                "connect_certificate": other[0].cert,
                                "connect_private_key": other[0].key,
                                "verify_name_on_connect": False})  # fmt: skip
    sub = s.declare_subscriber(state_key(SWARM, 0), zenoh.handlers.FifoChannel(64))
    token = s.liveliness().declare_token(alive_key(SWARM, 5))
    for _ in range(3):
        s.put(state_key(SWARM, 0), encode(st(0, 777, 9.0)))
    assert not _wait(lambda: list(s.info.routers_zid()) or list(s.info.peers_zid()), 1.5)
    for k in range(1, 4):
        a.publish(st(0, k))
        assert b.wait_for_tick(k, 5.0) == {0: st(0, k)}  # never the forgery
    heard = []  # what the rogue's subscriber got: its own puts (delivered locally) at most
    while (x := sub.try_recv()) is not None:
        heard.append(decode(x.payload.to_bytes()).tick)
    assert set(heard) <= {777} and 5 not in b.alive_agents()
    token.undeclare()


@pytest.mark.parametrize("acl", [True, False])
def test_router_acl_agent_may_publish_only_its_own_key(pki, opened, acl):
    """Agent 2 (valid certificate) forges agent 1's state and agent 5's token through the
    router; with the ACL the router drops both and agent 2's own state still arrives; without
    it (negative control) the forgeries reach the victim."""
    ep = start_router(pki, opened, acl=acl)
    victim = client(pki, opened, ep, 0, [1, 2])
    t1, t2 = client(pki, opened, ep, 1, []), client(pki, opened, ep, 2, [])
    meet(victim, t1, t2)
    t1.publish(st(1, 0))
    assert _wait(lambda: victim.latest().get(1) is not None, 5.0)
    token = t2.session.liveliness().declare_token(alive_key(SWARM, 5))
    for k in range(3):
        t2.session.put(state_key(SWARM, 1), encode(st(1, 777 + k, 9.0)))
        t2.publish(st(2, k))  # its own key, after each forgery, on the same link
    own = lambda: (r := victim.latest().get(2)) is not None and r.msg.tick == 2  # noqa: E731
    assert _wait(own, 5.0)
    if acl:
        assert victim.latest()[1].msg == st(1, 0) and 5 not in victim.alive_agents()
    else:
        assert _wait(lambda: victim.latest()[1].msg.tick >= 777, 5.0)
        assert _wait(lambda: 5 in victim.alive_agents(), 5.0)
    token.undeclare()


@pytest.mark.parametrize("who", [3, 2], ids=["non_member", "member"])
def test_a_valid_certificate_of_a_non_member_cannot_subscribe(pki, opened, who):
    """Agent 3's certificate is signed by the swarm CA but the ACL names agents 0..2 only: its
    subscription to agent 0's state gets nothing (default deny); agent 2's (a member: the
    positive control) gets every state."""
    ep = start_router(pki, opened)
    a = client(pki, opened, ep, 0, [])
    b = client(pki, opened, ep, 1, [0, who])  # a member: hears agent 0, sees who is alive
    s = zenoh.open(client_tls_config([ep], pki[1][who]))
    opened.append(s)
    sub = s.declare_subscriber(state_key(SWARM, 0), zenoh.handlers.FifoChannel(64))
    token = s.liveliness().declare_token(alive_key(SWARM, who))  # noqa: F841 - kept alive
    meet(a, b)
    if who == 2:  # a member's token passes the router: it is seen before the states go out
        assert _wait(lambda: 2 in b.alive_agents(), 5.0)
    for k in range(5):
        a.publish(st(0, k))
        assert _wait(lambda k=k: (r := b.latest().get(0)) is not None and r.msg == st(0, k), 5.0)
    got = []
    _wait(lambda: (x := sub.try_recv()) is not None and got.append(x) is None and len(got) >= 5,
          5.0 if who == 2 else 0.5)  # fmt: skip
    if who == 2:
        assert len(got) == 5
    else:
        assert got == [] and 3 not in b.alive_agents()


def test_a_zenoh_config_file_gets_the_swarm_tls(pki, opened, tmp_path):
    """``[swarm] zenoh_config`` + ``zenoh_tls``: a user's client file with a tls/ endpoint gets
    the agent's certificate (``apply_tls``) and flies through the TLS router; the same file
    without it cannot connect; a tcp/ endpoint in it is an error naming the file."""
    from transports.zenoh_security import apply_tls
    from transports.zenoh_transport import load_config

    ep = start_router(pki, opened)
    f = tmp_path / "client.json5"
    f.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [ep], "timeout_ms": 1000},
                             "scouting": {"multicast": {"enabled": False}}}))  # fmt: skip
    a = client(pki, opened, ep, 0, [])
    conf = apply_tls(load_config(f), SWARM, MEMBERS, pki[1][1], "swarm.zenoh_config")
    acl = json.loads(str(conf)).get("access_control") or {}
    assert not acl.get("enabled")  # a client's ACL would judge the router: the router enforces it
    b = ZenohTransport(SWARM, 1, [0], conf)
    opened.append(b)
    meet(a, b)
    a.publish(st(0, 0))
    assert b.wait_for_tick(0, 5.0) == {0: st(0, 0)}
    with pytest.raises(zenoh.ZError):  # negative control: the bare file cannot reach the router
        opened.append(zenoh.open(load_config(f)))
    f.write_text(f.read_text().replace("tls/", "tcp/"))
    with pytest.raises(ValueError, match=r"swarm\.zenoh_config: tcp/127\.0\.0\.1:\d+: with TLS"):
        apply_tls(load_config(f), SWARM, MEMBERS, pki[1][1], "swarm.zenoh_config")


def test_example_tls_router_and_client_files_fly(pki, opened, tmp_path):
    """configs/zenoh/tls-router.json5 and tls-client.json5, placeholders replaced by real
    certificates and the port by a free one: two clients exchange a state through the router."""
    from pathlib import Path

    from test_security_zenoh import REPO

    port = free_base_port(1)
    d = Path(pki[0])
    files = {"router": ("tls-router.json5", "ROUTER", "router"), 0: ("tls-client.json5", "AGENT",
             "agent0"), 1: ("tls-client.json5", "AGENT", "agent1")}  # fmt: skip
    paths = {}
    for who, (name, ph, stem) in files.items():
        text = (REPO / "configs" / "zenoh" / name).read_text()
        assert "/path/to/CA_CERT.pem" in text and f"/path/to/{ph}_CERT.pem" in text
        text = text.replace("/path/to/CA_CERT.pem", str(d / "ca.crt"))
        text = text.replace(f"/path/to/{ph}_CERT.pem", str(d / f"{stem}.crt"))
        text = text.replace(f"/path/to/{ph}_KEY.pem", str(d / f"{stem}.key"))
        text = text.replace("127.0.0.1:7447", f"127.0.0.1:{port}").replace(
            '"swarm/swarm/', f'"swarm/{SWARM}/'
        )
        text = text.replace('"swarm.agent-', f'"{SWARM}.agent-')
        paths[who] = tmp_path / f"{who}.json5"
        paths[who].write_text(text)
    stop = threading.Event()
    th = threading.Thread(target=rt.run, args=(zenoh.Config.from_file(str(paths["router"])), stop))
    th.start()

    class Stopper:
        def close(self) -> None:
            stop.set()
            th.join(10.0)

    opened.append(Stopper())
    a = ZenohTransport(SWARM, 0, [], zenoh.Config.from_file(str(paths[0])))
    opened.append(a)
    b = ZenohTransport(SWARM, 1, [0], zenoh.Config.from_file(str(paths[1])))
    opened.append(b)
    meet(a, b)
    a.publish(st(0, 0))
    assert b.wait_for_tick(0, 5.0) == {0: st(0, 0)}


@pytest.mark.parametrize("acl", [True, False])
def test_the_viewer_reads_the_swarm_through_the_router_and_may_write_nothing(pki, opened, acl):
    """The live view as a client of the TLS router with its own certificate: the router lets
    each agent's view report in (its own key) and forwards states and reports to the viewer;
    the viewer's forged state of agent 1 and token of agent 5 are dropped there. Without the
    ACL (negative control) the forgeries reach the agents."""
    from swarm_ctl import config
    from swarm_ctl.view.live import ZenohFeed, viewer_config
    from swarm_ctl.view.model import ViewModel
    from transports.zenoh_security import viewer_tls_files, with_tls

    ep = start_router(pki, opened, acl=acl)
    victim = client(pki, opened, ep, 0, [1])
    t1 = client(pki, opened, ep, 1, [])
    assert victim.wait_for_peers({1}, 10.0) == {1}
    m = ViewModel.for_scenario(config.load(None))
    m.swarm_id = SWARM
    feed = ZenohFeed(m, with_tls(viewer_config(endpoints=[ep]), viewer_tls_files(pki[0]), "x"))
    opened.append(feed)

    def seen() -> bool:
        t1.publish(st(1, 1, x=3.0))
        t1.put_aux("view", json.dumps({"t_s": 0.005, "missed": 7, "hold": 0}).encode())
        return 1 in m.latest and m.missed_at(1)[0] == 7

    assert _wait(seen, 15.0) and m.latest[1].x == 3.0 and m.dropped == 0
    token = feed._session.liveliness().declare_token(alive_key(SWARM, 5))
    for k in range(3):
        feed._session.put(state_key(SWARM, 1), encode(st(1, 777 + k, 9.0)))
        t1.publish(st(1, 2 + k))
    real = lambda: (r := victim.latest().get(1)) is not None and r.msg.tick == 4  # noqa: E731
    if acl:
        assert _wait(real, 5.0) and victim.latest()[1].msg == st(1, 4)
        assert not _wait(lambda: 5 in victim.alive_agents(), 1.0)
    else:
        # the forgery lands: put again until it is the victim's latest (the two sessions'
        # samples interleave at the router, so t1's tick 4 may arrive after the forged ones)
        def forged() -> bool:
            feed._session.put(state_key(SWARM, 1), encode(st(1, 780, 9.0)))
            return victim.latest()[1].msg.tick >= 777

        assert _wait(forged, 5.0)
        assert _wait(lambda: 5 in victim.alive_agents(), 5.0)
    token.undeclare()
