"""Shared settings of the system tests: real processes (SITL + agents) on 127.0.0.1."""

from __future__ import annotations

import itertools
import os

import pytest

# every launch in this session gets its own block of ports (10 per agent range is plenty)
_offsets = itertools.count(start=1000 + (os.getpid() % 50) * 400, step=200)

# a faster setup for tests: 2 m altitude, common start 5 s after the SITL's boot
FAST_SETUP = {"vehicle": {"altitude_m": 2.0}, "swarm": {"start_s": 5.0}}


@pytest.fixture
def port_offset() -> int:
    """A port offset no other launch of this test session uses."""
    return next(_offsets)
