"""Zenoh integration: real sessions on 127.0.0.1 (multicast off), in one process and across
OS processes: impersonation and malformed samples, liveliness of killed and hung processes,
exit without close, and a router with clients from configs/zenoh/client.json5."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from transport_testutil import free_base_port, unique_swarm_id

from transports import StateMsg, encode, make_transport
from transports.zenoh_transport import (
    ZenohTransport,
    alive_key,
    load_config,
    local_peer_config,
    open_local,
    parse_agent_key,
    state_key,
)

pytestmark = pytest.mark.timeout(40)

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
PEER_PROC = HERE / "transport_peer_proc.py"


def st(agent: int, tick: int) -> StateMsg:
    return StateMsg(agent, tick, tick * 0.005, 1.0, 2.0, 0.3)


# -- pure helpers ----------------------------------------------------------------------------
def test_keys_and_parse() -> None:
    assert state_key("s1", 4) == "swarm/s1/agent/4/state"
    assert alive_key("s1", 4) == "swarm/s1/agent/4/alive"
    assert parse_agent_key("swarm/s1/agent/4/state", "s1", "state") == 4
    for bad in [
        "swarm/s1/agent/*/state",
        "swarm/s1/agent/04/state",
        "swarm/s1/agent/-1/state",
        "swarm/s2/agent/4/state",
        "swarm/s1/agent/4/alive",
        "swarm/s1/agent/4/state/x",
        "swarm/s1/agent/٣/state",
    ]:
        assert parse_agent_key(bad, "s1", "state") is None, bad
    for bad_id in ["a/b", "*", "", "s$x", "a b"]:
        with pytest.raises(ValueError, match="swarm_id"):
            state_key(bad_id, 0)


def test_local_peer_config_is_explicit_loopback() -> None:
    c = local_peer_config("s", 2, 30000, [0, 1, 2, 3])
    assert json.loads(c.get_json("mode")) == "peer"
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:30002"]
    assert json.loads(c.get_json("connect/endpoints")) == [
        f"tcp/127.0.0.1:{p}" for p in (30000, 30001)
    ]
    assert json.loads(c.get_json("transport/link/tx/lease")) == 1000


@pytest.mark.parametrize("name", ["router", "client", "peer-local"])
def test_example_configs_load(name: str) -> None:
    c = load_config(REPO / "configs" / "zenoh" / f"{name}.json5")
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("transport/link/tx/lease")) == 1000
    assert "127.0.0.1" in c.get_json(
        "listen/endpoints" if name != "client" else "connect/endpoints"
    )


def test_factory_needs_one_config_source() -> None:
    with pytest.raises(ValueError, match="exactly one of"):
        make_transport("zenoh", swarm_id="s", agent_id=0, in_neighbours=[])


# -- in one process --------------------------------------------------------------------------
@pytest.mark.parametrize("subscription", ["per_neighbour", "wildcard"])
def test_impersonation_and_malformed_dropped(subscription: str) -> None:
    """Agent 0's session sends forged and malformed samples, then a legit one, over the same
    link (FIFO): when the legit one is in, every forged one has been judged."""
    swarm, ids = unique_swarm_id(), [0, 1, 3]
    base = free_base_port(4)
    topo = {0: [], 1: [0], 3: []}
    ts = [open_local(swarm, i, topo[i], base, ids, subscription=subscription) for i in ids]
    try:
        a0, a1 = ts[0], ts[1]
        assert a0.wait_for_peers({1, 3}, 10.0) == {1, 3}
        assert a1.wait_for_peers({0, 3}, 10.0) == {0, 3}
        s, k0, k3 = a0.session, state_key(swarm, 0), state_key(swarm, 3)
        good = encode(st(0, 9))
        flipped = bytearray(good)
        flipped[30] ^= 0x10
        forged = [
            (k0, encode(st(5, 9))),  # payload claims agent 5 on agent 0's key
            (f"swarm/{swarm}/agent/*/state", good),  # wildcard put matching every subscriber
            (k0, b"junk"),
            (k0, good[:40]),
            (k0, bytes(flipped)),
            (k0, b"SWST\x07" + bytes(83)),
            (k3, encode(st(0, 9))),  # non-neighbour key, claims to be agent 0
            (k3, encode(st(3, 9))),  # non-neighbour key, honest id
        ]
        # BLOCK: the attacker's burst must arrive whole for the counts below (with DROP a
        # starved tx queue drops some of it)
        block = zenoh.CongestionControl.BLOCK
        for key, payload in forged:
            s.put(key, payload, express=True, congestion_control=block)
        s.delete(k0, express=True, congestion_control=block)
        a0.publish(st(0, 1))
        got = a1.wait_for_tick(1, timeout_s=5.0)
        assert got == {0: st(0, 1)}  # nothing forged got in, tick 9 included
        dropped = a1.stats.dropped
        expected = {
            "id_mismatch": 1,
            "bad_key": 2,  # the wildcard put and the delete
            "bad_magic": 1,
            "bad_length": 1,
            "bad_crc": 1,
            "bad_version": 1,
        }
        if subscription == "wildcard":
            # the non-neighbour keys reach a wildcard subscriber and are judged there
            expected["id_mismatch"] += 1
            expected["not_neighbour"] = 1
        # per_neighbour: Zenoh never routes agent 3's key to agent 1 (not counted: not sent)
        assert dropped == expected
        assert a1.stats.received == 1
    finally:
        for t in ts:
            t.close()


def test_restarted_neighbour_is_redialled() -> None:
    """Agent 1 dials agent 0 (lower id); when 0 closes and comes back on its port, agent 1
    re-establishes the link, sees the token again and accepts the new incarnation's ticks."""
    swarm, base = unique_swarm_id(), free_base_port(2)
    with open_local(swarm, 1, [0], base, [0, 1]) as b:
        with open_local(swarm, 0, [], base, [0, 1]) as a:
            assert b.wait_for_peers({0}, 10.0) == {0} and a.wait_for_peers({1}, 10.0) == {1}
            a.publish(st(0, 50))
            assert b.wait_for_tick(50, 5.0)[0].tick == 50
        assert b.wait_for_peers({0}, 5.0, alive=False) == set()
        with open_local(swarm, 0, [], base, [0, 1]) as a:
            assert b.wait_for_peers({0}, 10.0) == {0} and a.wait_for_peers({1}, 10.0) == {1}
            a.publish(st(0, 0))
            assert b.wait_for_tick(0, 5.0)[0] == st(0, 0)
        assert b.stats.dropped == {}


def test_factory_with_config_file(tmp_path: Path) -> None:
    base = free_base_port(2)
    for i in (0, 1):
        conf = {
            "mode": "peer",
            "listen": {"endpoints": [f"tcp/127.0.0.1:{base + i}"]},
            "connect": {"endpoints": [f"tcp/127.0.0.1:{base}"] if i else []},
            "scouting": {"multicast": {"enabled": False}, "delay": 0},
        }
        (tmp_path / f"p{i}.json5").write_text(json.dumps(conf))
    swarm = unique_swarm_id()
    common = {"swarm_id": swarm}
    with (
        make_transport(
            "zenoh", agent_id=0, in_neighbours=[], config_file=tmp_path / "p0.json5", **common
        ) as a,
        make_transport(
            "zenoh", agent_id=1, in_neighbours=[0], config_file=tmp_path / "p1.json5", **common
        ) as b,
    ):
        assert isinstance(b, ZenohTransport)
        assert b.wait_for_peers({0}, 10.0) == {0} and a.wait_for_peers({1}, 10.0) == {1}
        a.publish(st(0, 2))
        assert b.wait_for_tick(2, 5.0) == {0: st(0, 2)}


def test_wait_for_peers_times_out_bounded() -> None:
    base = free_base_port(3)
    with open_local(unique_swarm_id(), 0, [1], base, [0, 1, 2]) as t:
        t0 = time.monotonic()
        assert t.wait_for_peers({1, 2}, timeout_s=0.3) == set()
        assert time.monotonic() - t0 < 0.3 + 2.0
        assert t.alive() == set()


# -- across OS processes ---------------------------------------------------------------------
class Child:
    """A transport_peer_proc.py subprocess with a line reader (no blocking reads in tests)."""

    def __init__(self, args: list[str]) -> None:
        env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
        self.proc = subprocess.Popen(
            [sys.executable, str(PEER_PROC), *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def expect(self, text: str, timeout_s: float) -> None:
        line = self.lines.get(timeout=timeout_s)
        assert line == text, line

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
        self.proc.wait(timeout=10)


@pytest.fixture
def children() -> Iterator[list[Child]]:
    made: list[Child] = []
    yield made
    for c in made:
        c.kill()


def test_cross_process_state_impersonation_kill_and_hang(children: list[Child]) -> None:
    """Agent 1 (here) hears agents 0 and 2, each a real OS process. Agent 2 also forges.
    SIGKILL of 0 is seen within ~1 s (the token goes with the TCP link); SIGSTOP of 2 (a hung
    process) is seen after the 1000 ms lease."""
    swarm, ids, base = unique_swarm_id(), "0,1,2", free_base_port(4)
    children.append(Child([swarm, str(base), "0", ids, ""]))
    children.append(Child([swarm, str(base), "2", ids, "", "--forge"]))
    with open_local(swarm, 1, [0, 2], base, [0, 1, 2]) as me:
        assert me.wait_for_peers({0, 2}, timeout_s=20.0) == {0, 2}
        for c in children:
            c.expect("ready", timeout_s=20.0)
        got = me.wait_for_tick(0, timeout_s=5.0)
        assert {j: (m.agent_id, m.x_m) for j, m in got.items()} == {0: (0, 0.0), 2: (2, 2.0)}
        # Agent 2's forgeries went before its legit tick 0 on the same link.
        assert me.stats.dropped == {"id_mismatch": 1, "bad_magic": 1}
        assert me.alive() == {0, 2}

        t0 = time.monotonic()
        children[0].proc.send_signal(signal.SIGKILL)
        assert me.wait_for_peers({0}, timeout_s=5.0, alive=False) == set()
        killed_s = time.monotonic() - t0

        t0 = time.monotonic()
        children[1].proc.send_signal(signal.SIGSTOP)
        assert me.wait_for_peers({2}, timeout_s=8.0, alive=False) == set()
        hung_s = time.monotonic() - t0
        print(f"liveliness loss: SIGKILL {killed_s * 1e3:.1f} ms, SIGSTOP {hung_s * 1e3:.0f} ms")
        assert killed_s < 1.0
        assert hung_s < 3.0  # lease 1000 ms; never assert a tight figure
        assert me.alive() == set()
        t0 = time.monotonic()
    close_s = time.monotonic() - t0
    print(f"close with a hung peer: {close_s:.2f} s, error {me.close_error!r}")
    assert close_s < 15.0  # bounded; close() never raises


def test_exit_without_close_does_not_hang() -> None:
    """The pitfall: a process with callback subscribers that never closes its session hangs at
    exit. The transport's exit hook closes it before the interpreter joins threads."""
    base = free_base_port(2)
    code = (
        "from transports.zenoh_transport import open_local\n"
        f"t = open_local('x', 0, [1], {base}, [0, 1])\n"
        "print('opened', flush=True)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=20
    )
    assert out.returncode == 0 and out.stdout.strip() == "opened", out.stderr


# -- router and clients ------------------------------------------------------------------------
def test_router_with_clients_from_config(tmp_path: Path) -> None:
    port = free_base_port(1)
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    router = subprocess.Popen(
        [sys.executable, "-m", "transports.router", "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(
            target=lambda: [lines.put(x.strip()) for x in router.stdout],  # type: ignore[union-attr]
            daemon=True,
        ).start()
        assert lines.get(timeout=15.0).endswith(" up")
        swarm = unique_swarm_id()

        def client(i: int, nbrs: list[int]) -> ZenohTransport:
            conf = load_config(REPO / "configs" / "zenoh" / "client.json5")
            conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
            t = make_transport("zenoh", swarm_id=swarm, agent_id=i, in_neighbours=nbrs, config=conf)
            assert isinstance(t, ZenohTransport)
            return t

        with client(0, []) as a, client(1, [0]) as b:
            assert b.wait_for_peers({0}, 10.0) == {0}
            assert a.wait_for_peers({1}, 10.0) == {1}
            a.publish(st(0, 3))
            assert b.wait_for_tick(3, timeout_s=5.0) == {0: st(0, 3)}
            # through the router, not directly: clients have no peer links
            assert len(a.session.info.routers_zid()) == 1 and a.session.info.peers_zid() == []
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=10) == 0
        assert lines.get(timeout=5.0) == "router closed"
    finally:
        if router.poll() is None:
            router.kill()
            router.wait(timeout=10)
