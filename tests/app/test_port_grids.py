"""The launching tests' port offsets (tests/ports_testlib.py): every port of every launch the
grids can hand out, for any session and any number of xdist workers, lies below the kernel's
ephemeral range (a port there can be taken by an outgoing connection between the launch's
check and its bind); no two blocks share a port; two workers of one session never take the
same block."""

from __future__ import annotations

import functools
import itertools

import pytest
from ports_testlib import SYSTEM_GRID, VIEW_GRID, WIDE_OFFSETS, ephemeral_low, grid_offsets

from swarm_ctl import config, ports
from swarm_ctl.launch import scenario_data

WORKERS = (1, 2, 3, 4, 8)


@functools.cache
def _ports(count: int | None) -> frozenset[int]:
    """Every port a launch at offset 0 binds or sends to (GCS included)."""
    sc = config.parse(scenario_data("paper", count=count)[1])
    return frozenset([p for _, _, p in ports.needed_ports(sc)] + [sc.swarm.gcs_port])


def _block(off: int) -> frozenset[int]:
    """A grid block's ports: a paper launch and its twin at + 100 (tests that launch twice),
    or a --count swarm of up to 30 followers (``--count 16`` and smaller fit inside), and a
    Zenoh router run by hand at 7450 + 50 (tests/system/test_system_fabric.py)."""
    base = _ports(None) | _ports(30) | {config.SwarmConfig().zenoh_base_port + 50}
    return frozenset(p + o for p in base for o in (off, off + 100))


def _wide(off: int) -> frozenset[int]:
    return frozenset(p + off for p in _ports(40))


def _grid_offsets(grid: tuple[int, int, int]) -> set[int]:
    """Every offset the grid hands out: any session, any worker count, one full cycle."""
    seen = set()
    for n in WORKERS:
        for session in range(0, 400):
            for w in range(n):
                seen |= set(itertools.islice(grid_offsets(grid, w, n, session), 100))
    return seen


def test_every_port_of_every_test_launch_is_below_the_ephemeral_range_and_not_privileged():
    blocks = [_block(o) for g in (SYSTEM_GRID, VIEW_GRID) for o in _grid_offsets(g)]
    blocks += [_wide(o) for o in WIDE_OFFSETS]
    every = frozenset().union(*blocks)
    assert min(every) >= 1024
    assert max(every) < ephemeral_low(), (max(every), ephemeral_low())


def test_no_two_blocks_share_a_port():
    blocks = {("grid", o): _block(o) for g in (SYSTEM_GRID, VIEW_GRID) for o in _grid_offsets(g)}
    blocks |= {("wide", o): _wide(o) for o in WIDE_OFFSETS}
    for (a, pa), (b, pb) in itertools.combinations(blocks.items(), 2):
        assert not pa & pb, (a, b, sorted(pa & pb)[:5])


@pytest.mark.parametrize("n", WORKERS)
def test_two_workers_of_one_session_never_take_the_same_block(n):
    for session in (0, 1, 12345, 99991):
        taken: dict[int, int] = {}
        for w in range(n):
            for off in itertools.islice(grid_offsets(SYSTEM_GRID, w, n, session), 200):
                assert taken.setdefault(off, w) == w, (session, n, off)
