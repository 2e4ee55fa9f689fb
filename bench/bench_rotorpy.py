"""The rotorpy frame against the first-order multicopter frame: cost and step responses.

- cost: CPU µs per vehicle-tick of ``SitlCore.advance`` (4 lock-step vehicles under velocity
  setpoints, one setpoint per vehicle per tick decoded by the vehicle, no telemetry encoded)
  in the unicycle, multicopter and rotorpy frames (best of 3 slices);
- step responses, below the socket through the same personality and guidance: a LOCAL_NED
  velocity step 0 -> 2 m/s north (3 s), then a yaw-rate step 0 -> 0.5 rad/s (2 s), for the
  multicopter frame with each autopilot's default limits and for rotorpy; the first-order
  time constant τ that best fits rotorpy's velocity step (least squares), printed and, with ``--figure PNG``, drawn.

Usage: python bench/bench_rotorpy.py [--ticks N] [--figure docs/img/rotorpy-step.png]
Needs the extra swarm-ctl[rotorpy].
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import numpy as np  # noqa: E402
from bench_sitl import _airborne, _pack, _setpoints  # noqa: E402

from sitl_sim.config import SitlConfig  # noqa: E402
from sitl_sim.core import SitlCore  # noqa: E402
from sitl_sim.mav import M  # noqa: E402

T = 0.005
VEL_YAWRATE = 1479


def _core(n: int, personality: str, frame: str) -> tuple[SitlCore, list]:
    cfg = SitlConfig.fleet(
        n, personality, dt_s=T, clock="lockstep", frame=frame, gcs_enabled=False,
        start_unix_s=1.7e9,
    )  # fmt: skip
    core = SitlCore(cfg)
    return core, _airborne(core, personality)


def cost(frame: str, ticks: int, n: int = 4) -> float:
    """CPU µs per vehicle-tick of setpoint decoding + ``advance`` (best of 3 slices)."""
    core, clients = _core(n, "ardupilot", frame)
    best = math.inf
    for _ in range(3):
        t0 = time.process_time()
        for _ in range(ticks):
            _setpoints(core, clients)
            core.advance()
        best = min(best, (time.process_time() - t0) / ticks / n * 1e6)
    return best


def response(personality: str, frame: str) -> dict[str, np.ndarray]:
    """Velocity step then yaw-rate step of one vehicle: t (s), v_north (m/s), yaw rate (rad/s,
    ccw: the paper's w), from the plant's own state each tick."""
    core, (mav,) = _core(1, personality, frame)
    v = core.vehicles[0]
    t, vn, w = [], [], []
    settle = round(1.0 / T)  # 1 s at rest first (the airborne helper's last setpoint moved it)
    for k in range(-settle, round(5.0 / T)):
        rate = 0.5 if k * T >= 3.0 else 0.0  # paper w ccw: MAVLink yaw rate −w
        vel = 2.0 if k >= 0 and k * T < 3.0 else 0.0
        m = M.MAVLink_set_position_target_local_ned_message(
            core.stamp_ms, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_YAWRATE, 0, 0, 0, vel, 0, 0,
            0, 0, 0, 0, -rate,
        )  # fmt: skip
        core.handle(0, _pack(mav, m))
        th0 = float(core.state.pose[0, 2])
        core.advance()
        if k >= 0:
            t.append((k + 1) * T)  # the state at the end of step k
            vn.append(v.mc_vel[1])
            w.append((float(core.state.pose[0, 2]) - th0) / T)
    return {"t": np.array(t), "vn": np.array(vn), "w": np.array(w)}


def first_order(t: np.ndarray, tau: float, v_final: float, t0: float = 0.0) -> np.ndarray:
    """The first-order step from rest at t0: v_final (1 − exp(−(t − t0)/τ)) (t: the end of
    each step, the first step already flown with the new setpoint, as the SITL flies it)."""
    s = np.clip(t - t0, 0.0, None)
    return v_final * -np.expm1(-s / tau)


def fit_tau(t: np.ndarray, v: np.ndarray, v_final: float) -> float:
    """Least-squares τ of ``first_order`` to (t, v)."""
    from scipy.optimize import minimize_scalar

    res = minimize_scalar(
        lambda tau: float(np.sum((first_order(t, tau, v_final) - v) ** 2)),
        bounds=(0.01, 3.0),
        method="bounded",
    )
    return float(res.x)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=400, help="ticks per cost slice")
    ap.add_argument("--figure", default="", help="write the step responses to this PNG")
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPU(s)")
    for frame in ("unicycle", "multicopter", "rotorpy"):
        print(f"cost  {frame:12s} {cost(frame, args.ticks):8.1f} µs per vehicle-tick")
    curves = {
        "multicopter, ardupilot": response("ardupilot", "multicopter"),
        "multicopter, px4": response("px4", "multicopter"),
        "rotorpy": response("ardupilot", "rotorpy"),
    }
    rp = curves["rotorpy"]
    step = rp["t"] < 3.0
    tau = fit_tau(rp["t"][step], rp["vn"][step], 2.0)
    over = (rp["vn"][step].max() / 2.0 - 1.0) * 100.0
    rise = rp["t"][np.argmax(rp["vn"] >= 2.0 * (1 - math.exp(-1)))]
    print(f"rotorpy velocity step: best first-order τ {tau:.3f} s, 63 % at {rise:.3f} s, "
          f"overshoot {over:.1f} %")  # fmt: skip
    for name, c in curves.items():
        r = c["t"][np.argmax(c["vn"] >= 2.0 * (1 - math.exp(-1)))]
        late = c["t"] >= 3.0
        wr = c["t"][late][np.argmax(c["w"][late] >= 0.5 * (1 - math.exp(-1)))] - 3.0
        print(f"{name:24s} velocity 63 % at {r:.3f} s, v(3 s) {c['vn'][step][-1]:.3f} m/s; "
              f"yaw rate 63 % {wr:.3f} s after the step")  # fmt: skip
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
        for name, c in curves.items():
            a1.plot(c["t"][step], c["vn"][step], label=name)
            a2.plot(c["t"][~step] - 3.0, c["w"][~step], label=name)
        a1.plot(rp["t"][step], first_order(rp["t"][step], tau, 2.0), "k--",
                label=f"first order, τ = {tau:.2f} s (fit to rotorpy)")  # fmt: skip
        a1.set(xlabel="t (s)", ylabel="v north (m/s)", title="velocity step 0 → 2 m/s north")
        a2.set(xlabel="t after the step (s)", ylabel="yaw rate (rad/s, ccw)",
               title="yaw-rate step 0 → 0.5 rad/s")  # fmt: skip
        for a in (a1, a2):
            a.grid(alpha=0.3)
            a.legend(fontsize=8, loc="lower right")
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
        print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
