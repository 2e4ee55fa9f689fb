"""The multicopter frame's autopilot loops above the velocity loop, as pure maths.

Frame: the paper's planar frame (x east, y north in metres, heading θ counter-clockwise from
east, radians); velocities are world-frame (v_east, v_north) in m/s. The velocity loop itself
(lag τ, drag, wind as air velocity, speed / acceleration / jerk / yaw-rate limits) is the
plant of ``swarm_common.multicopter``, shared with the reference simulation. Here:

- a position controller turns a position target into a desired ground velocity
  ``v_des = dir · min(speed, K_POS · distance, stopping_speed)`` (a proportional controller
  with a speed limit that brakes within the vehicle's acceleration, jerk and lag, the shape
  of ArduCopter's and PX4's position loops); a steady wind w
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


def stopping_speed(dist_m: float, accel_m_s2: float, jerk_m_s3: float, lag_s: float) -> float:
    """The fastest speed (m/s) from which the velocity loop stops within ``dist_m``: braking
    at ``accel_m_s2`` reached at ``jerk_m_s3`` behind a first-order lag ``lag_s`` needs
    v²/(2a) + v·b with b = a/j + τ, so v = √((a b)² + 2 a d) − a b (inf without an
    acceleration limit). ArduCopter's position controller brakes the same way (its
    ``sqrt_controller`` on the acceleration limit); without it a target far away is overshot
    by the braking distance the plant's acceleration and jerk limits add. b counts the jerk
    ramp from full acceleration to full braking (2a/j at a mean of 0: v·a/j)."""
    if accel_m_s2 == math.inf:
        return math.inf
    b = accel_m_s2 / jerk_m_s3 + lag_s
    ab = accel_m_s2 * b
    return math.sqrt(ab * ab + 2.0 * accel_m_s2 * dist_m) - ab


def position_to_velocity(
    x_m: float,
    y_m: float,
    tx_m: float,
    ty_m: float,
    speed_m_s: float,
    accel_m_s2: float = math.inf,
    jerk_m_s3: float = math.inf,
    lag_s: float = 0.0,
) -> tuple[float, float]:
    """Desired (v_east, v_north) toward the target (tx, ty): proportional, speed-limited, and
    no faster than the vehicle can stop from (``stopping_speed``)."""
    dx, dy = tx_m - x_m, ty_m - y_m
    dist = math.hypot(dx, dy)
    if dist < 1e-9:
        return 0.0, 0.0
    v = min(speed_m_s, K_POS * dist, stopping_speed(dist, accel_m_s2, jerk_m_s3, lag_s))
    return dx / dist * v, dy / dist * v


def yaw_rate_to_target(theta_rad: float, target_rad: float, max_rate_rad_s: float) -> float:
    """Paper-frame yaw rate w (ccw, rad/s) turning θ toward the target the short way."""
    err = float(wrap_angle(target_rad - theta_rad))
    return max(-max_rate_rad_s, min(max_rate_rad_s, K_YAW * err))
