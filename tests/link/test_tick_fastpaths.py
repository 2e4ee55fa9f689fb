"""Scalar fast paths of the tick give the very numbers of the general code."""

from __future__ import annotations

import math

import numpy as np

from swarm_common.frames import ned_to_paper
from swarm_common.model import wrap_angle

EDGES = [0.0, -0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, -2 * math.pi,
         1e-300, -1e-300, math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, 0.0), 1e300,
         math.inf, -math.inf, math.nan]  # fmt: skip


def test_wrap_angle_of_a_float_is_numpys_mod_bit_for_bit():
    a = np.concatenate([np.random.default_rng(3).uniform(-30, 30, 20_000), EDGES])
    with np.errstate(invalid="ignore"):
        ref = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
        assert (wrap_angle(a) == ref)[~np.isnan(ref)].all()
    fast = np.array([wrap_angle(float(v)) for v in a])
    assert all(type(wrap_angle(float(v))) is float for v in a[:10])
    same = (ref == fast) | (np.isnan(ref) & np.isnan(fast))
    assert same.all() and (np.signbit(ref) == np.signbit(fast)).all()
    # and ned_to_paper (the telemetry's conversion) uses it
    assert ned_to_paper(1.0, 2.0, 0.5)[2] == float(wrap_angle(np.array(math.pi / 2 - 0.5)))
