"""Hostile neighbour-state input: the codec + ``NeighbourStore.offer_payload`` path (what every
transport callback runs) with >= 100,000 payloads, and hostile publishers on a real Zenoh
session on 127.0.0.1 (multicast scouting off).

Every hostile payload is built so that its drop reason is known by construction (the wire
layout of ``transports.codec``, not the decoder, decides it), the counts by ``DropReason``
must match exactly, and the agent's view (``latest()``) must hold only the genuine states.
"""

from __future__ import annotations

import random
import struct
import threading
import time
import zlib
from collections import Counter

import pytest
import zenoh
from transport_support import free_base_port, unique_swarm_id

from transports import StateMsg, encode
from transports.base import NeighbourStore
from transports.codec import MAGIC, VERSION, WIRE_SIZE, DropReason
from transports.zenoh_transport import open_local, state_key

pytestmark = pytest.mark.timeout(60)

SEED = 4242
N_HOSTILE = 100_000
R = DropReason
_BODY = struct.Struct("<4sBxHIq8d")


def st(agent: int, tick: int, x: float = 1.0) -> StateMsg:
    return StateMsg(agent, tick, tick * 0.005, x, 2.0, 0.3, 0.5, -0.1, 0.4, -0.05)


def raw(magic=MAGIC, version=VERSION, flags=0, agent=0, tick=0, floats=(0.0,) * 8) -> bytes:
    """A message with a correct CRC over any field values (what a hostile sender can do)."""
    body = _BODY.pack(magic, version, flags, agent, tick, *floats)
    return body + struct.pack("<I", zlib.crc32(body))


def hostile(
    rng: random.Random, good: bytes, newest: dict[int, int]
) -> tuple[int | None, object, R]:
    """One hostile (key_id, payload, expected reason); ``newest`` is the store's tick per
    neighbour (0 and 2 are neighbours of agent 1; 3 is not)."""
    r = rng.random()
    fl = [rng.uniform(-10, 10) for _ in range(8)]
    if r < 0.15:
        data = rng.randbytes(rng.randrange(0, 200))
        if data[:4] == MAGIC:
            data = b"X" + data
        return 0, data, R.BAD_MAGIC
    if r < 0.27:
        n = rng.randrange(0, WIRE_SIZE)
        return 0, good[:n], R.BAD_MAGIC if n < 4 else R.BAD_LENGTH
    if r < 0.32:
        return 0, good + rng.randbytes(rng.randrange(1, 40)), R.BAD_LENGTH
    if r < 0.47:
        bit = rng.randrange(WIRE_SIZE * 8)
        f = bytearray(good)
        f[bit // 8] ^= 1 << (bit % 8)
        reason = R.BAD_MAGIC if bit < 32 else R.BAD_VERSION if bit < 40 else R.BAD_CRC
        return 0, bytes(f), reason
    if r < 0.55:
        fl[rng.randrange(8)] = rng.choice((float("nan"), float("inf"), float("-inf")))
        return 0, raw(agent=0, tick=newest[0] + 1, floats=fl), R.NON_FINITE
    if r < 0.60:
        return 0, raw(agent=0, tick=-rng.randrange(1, 2**62), floats=fl), R.BAD_RANGE
    if r < 0.65:
        v = rng.choice([v for v in range(256) if v != VERSION])
        return 0, raw(version=v, agent=0, tick=newest[0] + 1, floats=fl), R.BAD_VERSION
    if r < 0.68:
        return 0, raw(magic=b"SWSX", agent=0, tick=1), R.BAD_MAGIC
    if r < 0.70:
        return 0, rng.choice([None, "SWST", 7, [good], {"a": good}]), R.BAD_TYPE
    if r < 0.73:
        return None, good, R.BAD_KEY
    if r < 0.80:  # a neighbour's key, another agent's id (impersonation)
        key = rng.choice((0, 2))
        return key, encode(st(rng.choice((2 - key, 5, 1)), 10**9)), R.ID_MISMATCH
    if r < 0.85:  # a non-neighbour's key claiming a neighbour's id
        return 3, encode(st(rng.choice((0, 2)), 10**9)), R.ID_MISMATCH
    if r < 0.88:  # a non-neighbour, honest about its id
        return 3, encode(st(3, 10**9)), R.NOT_NEIGHBOUR
    if r < 0.91:  # a neighbour's id, stamped implausibly far ahead of the receiver's clock
        j = rng.choice((0, 2))
        far = NeighbourStore.MAX_LEAD_TICKS + 1 + rng.randrange(10**9)
        return j, encode(st(j, newest[j] + far, x=77.0)), R.FUTURE
    # out of order: an older tick of a neighbour, genuine format (a replay or a delayed copy)
    j = rng.choice((0, 2))
    if newest[j] == 0:
        return j, raw(agent=j, tick=-1), R.BAD_RANGE
    return j, encode(st(j, rng.randrange(0, newest[j]), x=99.0)), R.STALE


def test_store_drops_100k_hostile_payloads_by_reason_exactly():
    rng = random.Random(SEED)
    store = NeighbourStore(1, [0, 2])
    newest = {0: -1, 2: -1}
    expected: Counter = Counter()
    genuine = 0
    last = {}
    t0 = time.perf_counter()
    hostile_count = 0
    tick = 0
    while hostile_count < N_HOSTILE:
        store.set_clock(tick)  # the receiver's own tick (its publish sets it in an agent)
        for j in (0, 2):  # the neighbours publish tick by tick ...
            m = st(j, tick, x=float(j))
            assert store.offer_payload(j, encode(m)) == m
            newest[j], last[j] = tick, m
            genuine += 1
        good = encode(last[0])
        for _ in range(10):  # ... and the attacker sends ten times as fast
            key, payload, reason = hostile(rng, good, newest)
            assert store.offer_payload(key, payload) is None, (key, payload, reason)
            expected[str(reason)] += 1
            hostile_count += 1
        tick += 1
    wall = time.perf_counter() - t0
    stats = store.stats()
    print(f"\nstore: {hostile_count} hostile payloads in {wall:.2f} s; drops {stats.dropped}")
    assert stats.dropped == dict(expected)
    assert set(expected) == {str(r) for r in DropReason}  # every reason exercised
    assert stats.received == genuine
    assert {j: r.msg for j, r in store.latest().items()} == last


@pytest.mark.parametrize("subscription", ["per_neighbour", "wildcard"])
def test_zenoh_hostile_publishers_only_genuine_states_get_in(subscription):
    """Agent 1 hears agents 0 and 2. Agent 2's session is hostile: it impersonates agent 0 on
    its own key and on a non-neighbour's key, puts on a wildcard key, replays its own old
    ticks, sends malformed payloads, all at more than 10x agent 0's genuine rate, then its
    honest marker (FIFO on its link: when the marker is in, every forgery has been judged)."""
    swarm, base = unique_swarm_id(), free_base_port(4)
    ids = [0, 1, 2, 3]
    topo = {0: [], 1: [0, 2], 2: [], 3: []}
    ts = {i: open_local(swarm, i, topo[i], base, ids, subscription=subscription) for i in ids}
    try:
        for i, t in ts.items():
            assert t.wait_for_peers(set(ids) - {i}, 10.0) == set(ids) - {i}
        a0, a1, a2 = ts[0], ts[1], ts[2]
        k2, k3 = (state_key(swarm, j) for j in (2, 3))
        wild = f"swarm/{swarm}/agent/*/state"
        a0.publish(st(0, 0))
        a2.publish(st(2, 1000))
        assert a1.wait_for_tick(0, 5.0) == {0: st(0, 0), 2: st(2, 1000)}
        rng = random.Random(SEED)
        plan: list[tuple[str, bytes, dict[str, int]]] = []
        wild_drops = 1 if subscription == "wildcard" else 2  # each matching subscriber
        for _ in range(3000):
            r = rng.random()
            if r < 0.2:
                plan.append((k2, encode(st(0, 10**6)), {"id_mismatch": 1}))
            elif r < 0.3:
                exp = {"id_mismatch": 1} if subscription == "wildcard" else {}  # not routed
                plan.append((k3, encode(st(0, 10**6)), exp))
            elif r < 0.35:
                exp = {"not_neighbour": 1} if subscription == "wildcard" else {}
                plan.append((k3, encode(st(3, 10**6)), exp))
            elif r < 0.45:
                plan.append((wild, encode(st(2, 10**6)), {"bad_key": wild_drops}))
            elif r < 0.7:
                plan.append((k2, encode(st(2, rng.randrange(0, 1000), x=66.0)), {"stale": 1}))
            elif r < 0.8:
                plan.append((k2, rng.randbytes(rng.randrange(0, 120)) + b"\x00", {}))
                data = plan[-1][1]
                plan[-1] = (k2, data, {"bad_length" if data[:4] == MAGIC else "bad_magic": 1})
            else:
                f = bytearray(encode(st(2, 10**6)))
                f[rng.randrange(8, WIRE_SIZE)] ^= 1 << rng.randrange(8)
                plan.append((k2, bytes(f), {"bad_crc": 1}))
        expected: Counter = Counter()
        for _, _, e in plan:
            expected.update(e)
        errors: list[BaseException] = []

        def attack() -> None:
            try:
                for key, payload, _ in plan:
                    a2.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            except BaseException as exc:
                errors.append(exc)

        thread = threading.Thread(target=attack, daemon=True)
        t0 = time.perf_counter()
        thread.start()
        genuine = 300  # agent 0's ticks while the flood runs (> 10x: 3000 hostile puts)
        for k in range(1, genuine + 1):
            a0.publish(st(0, k))
            got = a1.wait_for_tick(k, 5.0)
            assert got[0] == st(0, k) and got[2] == st(2, 1000), k
        thread.join(30.0)
        assert not thread.is_alive() and not errors, errors
        marker = 10**7
        a0.publish(st(0, marker))
        a2.publish(st(2, marker))
        assert a1.wait_for_tick(marker, 10.0) == {0: st(0, marker), 2: st(2, marker)}
        wall = time.perf_counter() - t0
        stats = a1.stats
        print(f"\nzenoh {subscription}: {len(plan)} hostile puts in {wall:.2f} s; {stats}")
        assert stats.dropped == dict(+expected)
        assert stats.received == 2 + genuine + 2  # initial states, agent 0's ticks, markers
        assert {j: r.msg for j, r in a1.latest().items()} == {0: st(0, marker), 2: st(2, marker)}
    finally:
        for t in ts.values():
            t.close()
