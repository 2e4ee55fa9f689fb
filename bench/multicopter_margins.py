"""Margins of the lag-aware observer (docs/multicopter.md §3), computed and measured.

For each observer (the paper's gains, the multicopter profile's) and each model lag τ_m:

- the spectral radius of the discrete linearised estimation-error map (observer.error_matrix,
  small residual: the INESO's inner branch, where its gains are constant);
- the exact stability limit of that loop (continuous, one channel): its characteristic
  polynomial τ s³ + (1 + τ l1) s² + (l1 + l2 τ_m) s + l2 is Hurwitz iff (1 + τ l1)(l1 + l2 τ_m)
  > τ l2, i.e. for every vehicle lag τ when l1 (l1 + l2 τ_m) ≥ l2, else for τ < τ* =
  (l1 + l2 τ_m) / (l2 − l1 (l1 + l2 τ_m));
- the loop gain |F L Δ|(jω) of the compensation loop under a factor-2 lag mismatch, analytic
  (continuous: F = l2 / (s² + l1 s + l2), L = 1 + τ_m s, Δ = 1/(τ s + 1) − 1/(τ_m s + 1));
- the same loop gain measured on the code itself: one vehicle's observer
  (observer.correct / predict / compensation) driven by a unicycle plant whose velocity lag is
  τ, the loop broken at the command: a sinusoidal compensation s(t) is flown, and the
  observer's own compensation output is read back; gain = amplitude out / amplitude in.

Writes docs/img/multicopter-margins.csv and .png. Run: python bench/multicopter_margins.py
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from swarm_common import vehicle
from swarm_ctl.core import observer
from swarm_ctl.core.observer import ObserverParams

DT = 0.005
PAPER = ObserverParams()
# the multicopter profile (configs/paper-multicopter.toml): α h(0) = 20, ζ g(0) = 100
DESIGN = ObserverParams(alpha=10.172598565961326, zeta=10.12927773359105)
OUT = Path(__file__).resolve().parent.parent / "docs" / "img"


def small_residual_gains(p: ObserverParams) -> tuple[float, float]:
    """(l1, l2) = (α h(0), ζ g(0)) of the observer near zero residual (1/s, 1/s²)."""
    e = p.effective()
    h = float(observer.gain(np.array([0.0]), e.gamma, e.varsigma, e.beta, e.inner_gain)[0])
    g = float(observer.gain(np.array([0.0]), e.eta, e.lam, e.chi, e.inner_gain)[0])
    return e.alpha * h, e.zeta * g


def tau_star(p: ObserverParams, tau_m: float) -> float:
    """The vehicle lag (s) beyond which the compensation loop is unstable (inf: none)."""
    l1, l2 = small_residual_gains(p)
    den = l2 - l1 * (l1 + l2 * tau_m)
    return math.inf if den <= 0.0 else (l1 + l2 * tau_m) / den


def analytic_loop_gain(p: ObserverParams, tau_m: float, tau: float, w: np.ndarray) -> np.ndarray:
    """|F L Δ|(jω) (continuous approximation)."""
    l1, l2 = small_residual_gains(p)
    s = 1j * w
    f = l2 / (s * s + l1 * s + l2)
    return np.abs(f * (1.0 + tau_m * s) * (1.0 / (tau * s + 1.0) - 1.0 / (tau_m * s + 1.0)))


def measured_loop_gain(p: ObserverParams, tau_m: float, tau: float, w_rad_s: float) -> float:
    """The loop gain at ω measured on the observer code (module docstring), forward channel,
    heading 0, amplitude 1 mm/s (inside the INESO's linear inner branch)."""
    pm = ObserverParams(**{**p.__dict__, "model_lag_s": tau_m, "model_frame": "unicycle"})
    lim = vehicle.VehicleLimits(velocity_lag_s=tau)
    pose = np.zeros((1, 3))
    plant = vehicle.initial_state(pose)
    obs = observer.init_observer(pose)
    amp = 1e-3
    periods = 12.0
    steps = int(periods * 2 * math.pi / w_rad_s / DT)
    steps = max(steps, int(8.0 / DT))
    t = np.arange(steps) * DT
    out = np.empty(steps)
    for k in range(steps):
        prev = obs
        obs, xi = observer.correct(obs, plant.pose, pm, DT)
        comp, _ = observer.compensation(prev, obs, plant.pose, pm, DT)
        out[k] = comp[0, 0]
        u = np.array([[amp * math.sin(w_rad_s * t[k]), 0.0]])
        obs = observer.predict(obs, plant.pose, u, xi, pm, DT)
        plant = vehicle.step(plant, u, np.zeros((1, 2)), DT, lim)
    late = t > t[-1] - 4.0 * 2 * math.pi / w_rad_s  # the last four periods, transient gone
    basis = np.stack([np.sin(w_rad_s * t[late]), np.cos(w_rad_s * t[late])], axis=1)
    coef, *_ = np.linalg.lstsq(basis, out[late], rcond=None)
    return float(np.hypot(*coef) / amp)


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    w = np.logspace(-1, 2.5, 400)
    rows: list[list[Any]] = []
    curves = {}
    for name, p in (("paper", PAPER), ("paper LESO", ObserverParams(kind="leso")),
                    ("design", DESIGN)):  # fmt: skip
        l1, l2 = small_residual_gains(p)
        rho = max(abs(np.linalg.eigvals(observer.error_matrix(p, DT))))
        print(f"{name}: l1 = {l1:.2f} 1/s, l2 = {l2:.1f} 1/s², ω_o = {math.sqrt(l2):.2f} rad/s, "
              f"damping {l1 / (2 * math.sqrt(l2)):.3f}, spectral radius {rho:.6f}")  # fmt: skip
        for tau_m in (0.1, 0.3, 0.6, 1.0):
            for factor in (2.0, 0.5):
                tau = factor * tau_m
                g = analytic_loop_gain(p, tau_m, tau, w)
                wpk = float(w[np.argmax(g)])
                meas = measured_loop_gain(p, tau_m, tau, wpk)
                ts = tau_star(p, tau_m)
                rows.append([name, tau_m, tau, l1, l2, rho, wpk, float(g.max()), meas, ts])
                print(f"  τ_m {tau_m} τ {tau}: peak |FLΔ| {g.max():.3f} at {wpk:.2f} rad/s, "
                      f"measured {meas:.3f}; unstable beyond τ* = {ts:.3g} s")  # fmt: skip
                if tau_m == 0.3 and name != "paper LESO":
                    curves[(name, tau)] = g
    with open(OUT / "multicopter-margins.csv", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["observer", "tau_m_s", "tau_s", "l1_1_s", "l2_1_s2", "spectral_radius",
                     "w_peak_rad_s", "loop_gain_peak_analytic", "loop_gain_peak_measured",
                     "tau_star_s"])  # fmt: skip
        wr.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for (name, tau), g in curves.items():
        ax.loglog(w, g, label=f"{name} observer, τ_m 0.3 s, vehicle τ {tau:g} s",
                  ls="-" if name == "paper" else "--")  # fmt: skip
    for r in rows:
        if r[1] == 0.3 and r[0] != "paper LESO":
            ax.plot(r[6], r[8], "ko", ms=4)
    ax.axhline(1.0, color="r", lw=0.8)
    ax.set_xlabel("ω (rad/s)")
    ax.set_ylabel("|F L Δ| (dots: measured on the code)")
    ax.set_title("compensation loop gain under a factor-2 lag mismatch (small gain: < 1)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / "multicopter-margins.png", dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main())
