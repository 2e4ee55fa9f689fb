"""The multicopter frame's autopilot loops above the velocity loop, as pure maths.

Frame: the paper's planar frame (x east, y north in metres, heading θ counter-clockwise from
east, radians); velocities are world-frame (v_east, v_north) in m/s. The velocity loop itself
(lag τ, drag, wind as air velocity, speed / acceleration / jerk / yaw-rate limits) is the
plant of ``swarm_common.multicopter``, shared with the reference simulation. Here:

- a position controller turns a position target into a desired ground velocity
  ``v_des = dir · min(speed, K_POS · distance)`` (a proportional controller with a speed limit,
  the shape of ArduCopter's and PX4's position loops far from the target); a steady wind w
  leaves the velocity loop's error (τ/τ_d) · w, which this loop corrects down to an offset
  (τ/τ_d) · w / K_POS downwind;
- yaw follows a yaw-rate command, or a yaw target through ``K_YAW`` with a rate limit.
"""

from __future__ import annotations

import math

from swarm_common.model import wrap_angle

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
