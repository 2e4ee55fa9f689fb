"""Metrics of runs that flew too little to measure: NaN, never an exception."""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl import metrics


def test_observer_metrics_of_a_follower_with_no_common_tick_are_nan():
    """A real-time launch that missed most ticks can leave no tick that every agent flew; its
    report must still be written (it raised IndexError on err[0])."""
    t = np.zeros(0)
    m = metrics.observer_metrics(t, np.zeros((0, 2)), np.zeros((0, 2)))
    assert all(math.isnan(v) for v in m.values())
    # the ordinary case is unchanged
    t = np.arange(5) * 0.5
    d = np.ones((5, 2))
    m = metrics.observer_metrics(t, d, d * 0.9)
    assert m["mse"] > 0 and math.isfinite(m["conv_s"])
