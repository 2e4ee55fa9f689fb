"""The multicopter frame: what ArduCopter GUIDED / PX4 OFFBOARD give a client, as pure maths.

Frame: the paper's planar frame (x east, y north in metres, heading θ counter-clockwise from
east, radians); velocities are world-frame (v_east, v_north) in m/s. Altitude is handled by the
autopilot (sitl_sim.modes), as in the unicycle frame.

Model of one tick of length T (exact for a constant command over the tick):

- a position controller turns a position target into a desired ground velocity
  ``v_des = dir · min(speed, K_POS · distance)`` (a proportional controller with a speed limit,
  the shape of ArduCopter's and PX4's position loops far from the target);
- the velocity loop is a first-order lag of time constant τ (``velocity_lag_s``; 0 in the
  scenario means ``DEFAULT_LAG_S`` here) on the ground velocity, with a feed-forward for the
  drag of still air; wind w (world-frame air velocity, m/s) adds the drag it changes, w/τ_d
  with the drag time constant τ_d (``DRAG_TIME_S``): dv/dt = (v_des − v)/τ + w/τ_d. In still
  air the vehicle reaches v_des exactly; a steady wind leaves a steady ground-velocity error
  (τ/τ_d) · w (a proportional velocity loop: no integrator) that a position target corrects
  down to an offset (τ/τ_d) · w / K_POS downwind;
- yaw follows a yaw-rate command, or a yaw target through ``K_YAW`` with a rate limit.
"""

from __future__ import annotations

import math

from swarm_common.model import wrap_angle

DEFAULT_LAG_S = 0.3  # velocity-loop time constant when the scenario gives none (s)
DRAG_TIME_S = 3.0  # drag time constant m / c_d (s): how hard the air pushes the airframe
K_POS = 1.0  # position loop gain (1/s)
K_YAW = 2.0  # yaw-angle loop gain (1/s)
K_ALT = 1.0  # altitude loop gain (1/s)


def position_to_velocity(
    x_m: float, y_m: float, tx_m: float, ty_m: float, speed_m_s: float
) -> tuple[float, float]:
    """Desired (v_east, v_north) toward the target (tx, ty): proportional, speed-limited."""
    dx, dy = tx_m - x_m, ty_m - y_m
    dist = math.hypot(dx, dy)
    if dist < 1e-9:
        return 0.0, 0.0
    v = min(speed_m_s, K_POS * dist)
    return dx / dist * v, dy / dist * v


def yaw_rate_to_target(theta_rad: float, target_rad: float, max_rate_rad_s: float) -> float:
    """Paper-frame yaw rate w (ccw, rad/s) turning θ toward the target the short way."""
    err = float(wrap_angle(target_rad - theta_rad))
    return max(-max_rate_rad_s, min(max_rate_rad_s, K_YAW * err))


def clip_speed(ve: float, vn: float, max_speed_m_s: float) -> tuple[float, float]:
    """Scale (ve, vn) down to at most max_speed_m_s (inf = no limit)."""
    s = math.hypot(ve, vn)
    if s > max_speed_m_s:
        return ve * max_speed_m_s / s, vn * max_speed_m_s / s
    return ve, vn


def step(
    pose: tuple[float, float, float],
    vel: tuple[float, float],
    v_des: tuple[float, float],
    w_rad_s: float,
    wind_m_s: tuple[float, float],
    dt_s: float,
    lag_s: float,
) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """One tick: (x, y, θ), (v_east, v_north) -> the same at k+1 (see the module docstring)."""
    lag = lag_s if lag_s > 0.0 else DEFAULT_LAG_S
    decay = math.exp(-dt_s / lag)
    out = []
    for i in range(2):
        v_ss = v_des[i] + wind_m_s[i] * lag / DRAG_TIME_S
        out.append(v_ss + (vel[i] - v_ss) * decay)
    ve, vn = out
    x, y, th = pose
    return (x + dt_s * ve, y + dt_s * vn, th + dt_s * w_rad_s), (ve, vn)
