"""Wind (input-channel disturbance) models, as pure functions of the step index.

The paper's disturbance d = (d1, d2) acts on the (v, w) input channels: d1 in m/s along the
heading, d2 in rad/s on the yaw rate (see swarm_common.vehicle). Every model here maps
(k, dt_s) -> (N, 2) deterministically; "random" models draw their parameters once from a
seeded generator at construction, so two runs with the same seed see the same wind.

Models:
- ``paper``: Section 5, d1 = 3 sin(0.0025k) + 1, d2 = e^(sin(0.0025k)) + 0.5 cos(0.0025k) + 0.5
  (``paper_alt`` reads d2 = e^(sin(0.0025k) + 0.5 cos(0.0025k)) + 0.5, see docs/paper.md §2);
- ``constant``: fixed (d1, d2);
- ``gust``: mean + amplitude · sin(2π f t + phase) per channel;
- ``turbulence``: Dryden-shaped band-limited noise, synthesised as a sum of sinusoids whose
  amplitudes follow the first-order Dryden spectrum Φ(ω) = σ² 2L/(πV) / (1 + (Lω/V)²), with
  seeded random phases (a standard spectral method for flight simulation);
- ``none``: zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np

WIND_KINDS = ("none", "paper", "paper_alt", "constant", "gust", "turbulence")


@dataclass(frozen=True)
class WindSpec:
    """Scenario description of one wind model (applies to every vehicle it is given to).

    kind: one of WIND_KINDS. mean: (d1, d2) offset for constant/gust/turbulence.
    amplitude, frequency_hz, phase_rad: per-channel gust sinusoid. sigma, length_m,
    airspeed_m_s, seed: turbulence intensity (per channel), scale length, reference speed, seed.
    """

    kind: str = "paper"
    mean: tuple[float, float] = (0.0, 0.0)
    amplitude: tuple[float, float] = (0.0, 0.0)
    frequency_hz: tuple[float, float] = (0.0, 0.0)
    phase_rad: tuple[float, float] = (0.0, 0.0)
    sigma: tuple[float, float] = (0.0, 0.0)
    length_m: float = 50.0
    airspeed_m_s: float = 5.0
    seed: int = 0


@dataclass(frozen=True)
class Wind:
    """A wind field for n vehicles: ``wind.at(k)`` -> (n, 2) disturbance at step k."""

    spec: WindSpec
    n: int
    dt_s: float
    # turbulence only (None for the other kinds): (n, 2, M) rad/s, amplitudes, phases
    _omega: np.ndarray | None = field(default=None, repr=False)
    _amp: np.ndarray | None = field(default=None, repr=False)
    _phase: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def build(cls, spec: WindSpec, n: int, dt_s: float, ids: tuple[int, ...] | None = None) -> Wind:
        """Construct for n vehicles. Turbulence phases of vehicle ``ids[r]`` (default r) come
        from the stream ``default_rng([spec.seed, id])``: a vehicle sees the same turbulence
        whether it is simulated alone or in a batch."""
        if spec.kind not in WIND_KINDS:
            raise ValueError(f"wind kind {spec.kind!r} not one of {WIND_KINDS}")
        omega = amp = phase = None
        if spec.kind == "turbulence":
            m = 64
            w_max = math.pi / dt_s * 0.5
            w_lo = 0.01 * spec.airspeed_m_s / spec.length_m
            w = np.geomspace(w_lo, min(w_max, 200.0 * spec.airspeed_m_s / spec.length_m), m + 1)
            wc = np.sqrt(w[1:] * w[:-1])
            dw = np.diff(w)
            lv = spec.length_m / spec.airspeed_m_s
            psd = (2.0 * lv / math.pi) / (1.0 + (lv * wc) ** 2)  # unit variance shape
            psd = psd / np.sum(psd * dw)
            a = np.sqrt(2.0 * psd * dw)  # unit-variance amplitudes
            sig = np.asarray(spec.sigma, dtype=float)
            amp = np.broadcast_to(sig[None, :, None] * a[None, None, :], (n, 2, m)).copy()
            omega = np.broadcast_to(wc, (n, 2, m)).copy()
            vids = range(n) if ids is None else ids
            phase = np.stack(
                [
                    np.random.default_rng([spec.seed, int(v)]).uniform(0.0, 2.0 * math.pi, (2, m))
                    for v in vids
                ]
            )
        return cls(spec=spec, n=n, dt_s=dt_s, _omega=omega, _amp=amp, _phase=phase)

    def at(self, k: int | np.ndarray) -> np.ndarray:
        """Disturbance (d1 m/s, d2 rad/s) for every vehicle at step k: shape (n, 2)."""
        s = self.spec
        out = np.empty((self.n, 2))
        if s.kind == "none":
            out[:] = 0.0
        elif s.kind in ("paper", "paper_alt"):
            a = 0.0025 * k
            sa, ca = math.sin(a), math.cos(a)
            out[:, 0] = 3.0 * sa + 1.0
            if s.kind == "paper":
                out[:, 1] = math.exp(sa) + 0.5 * ca + 0.5
            else:
                out[:, 1] = math.exp(sa + 0.5 * ca) + 0.5
        elif s.kind == "constant":
            out[:] = s.mean
        elif s.kind == "gust":
            t = k * self.dt_s
            for c in range(2):
                out[:, c] = s.mean[c] + s.amplitude[c] * math.sin(
                    2.0 * math.pi * s.frequency_hz[c] * t + s.phase_rad[c]
                )
        else:  # turbulence
            t = k * self.dt_s
            out[:] = np.asarray(s.mean) + np.sum(  # the turbulence arrays are set (build)
                cast(np.ndarray, self._amp)
                * np.sin(cast(np.ndarray, self._omega) * t + cast(np.ndarray, self._phase)),
                axis=-1,
            )
        return out

    def series(self, steps: int) -> np.ndarray:
        """The disturbance for steps 0..steps-1: shape (steps, n, 2)."""
        return np.stack([self.at(k) for k in range(steps)])
