"""The probing signal of docs/paper.md §4.3: a decaying sum of sines per follower, a
deterministic function of the agent id (so the reference and an agent probe identically)."""

from __future__ import annotations

import math

import numpy as np

_PROBE_W = np.array([0.7, 1.9, 3.7, 6.1])  # rad/s, incommensurate


def probe_phases(agent_id: np.ndarray) -> np.ndarray:
    """Phases (N, 2, M) of the probing sines: a fixed function of the agent id (golden-ratio
    sequence), so that the reference simulation and an agent process probe identically."""
    m = np.arange(_PROBE_W.size)
    return (
        2
        * np.pi
        * np.mod(
            agent_id[:, None, None] * 0.6180339887498949
            + (m + 2 * np.arange(2)[:, None]) * 0.41421356,
            1.0,
        )
    )


def probe_signal(
    t_s: float, phase_cs: tuple[np.ndarray, np.ndarray], amplitude: tuple, decay_s: float
) -> np.ndarray:
    """Decaying exploration A e^(−t/τ) Σ_m sin(ω_m t + φ_im) / 2 per channel, shape (N, 2).

    phase_cs = (cos φ, sin φ); computed as Σ_m [cos φ sin ω_m t + sin φ cos ω_m t], so that
    only M sines are evaluated per step, whatever N.
    """
    wt = _PROBE_W * t_s
    s = phase_cs[0] @ np.sin(wt) + phase_cs[1] @ np.cos(wt)
    return (0.5 * math.exp(-t_s / decay_s)) * np.asarray(amplitude) * s
