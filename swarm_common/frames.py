"""The one conversion between the paper's planar frame and MAVLink's NED frames.

Paper frame (docs/design.md §3): x east, y north (metres), heading θ counter-clockwise from +x
(east), forward speed v (m/s) along the heading, yaw rate w = dθ/dt (rad/s, counter-clockwise).
MAVLink LOCAL_NED: x north, y east, z down (metres), yaw clockwise from north (radians).
Hence x_paper = y_ned, y_paper = x_ned, θ = π/2 − yaw, w = −yaw_rate, altitude = −z_ned.
Body-frame velocity setpoints (MAV_FRAME_BODY_NED / BODY_OFFSET_NED): vx forward = v,
vy right = 0, yaw_rate = −w. Nothing else in the project converts frames.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_common.model import wrap_angle


def paper_to_ned(x_m: float, y_m: float, theta_rad: float) -> tuple[float, float, float]:
    """Paper (x east, y north, θ ccw from east) -> NED (north, east, yaw cw from north, wrapped)."""
    return y_m, x_m, float(wrap_angle(math.pi / 2.0 - theta_rad))


def ned_to_paper(north_m: float, east_m: float, yaw_rad: float) -> tuple[float, float, float]:
    """NED (north, east, yaw cw from north) -> paper (x east, y north, θ ccw from east, wrapped)."""
    return east_m, north_m, float(wrap_angle(math.pi / 2.0 - yaw_rad))


def yaw_rate_to_w(yaw_rate_rad_s: float) -> float:
    """MAVLink yaw rate (cw positive) -> paper w (ccw positive), rad/s."""
    return -yaw_rate_rad_s


def w_to_yaw_rate(w_rad_s: float) -> float:
    """Paper w (ccw positive) -> MAVLink yaw rate (cw positive), rad/s."""
    return -w_rad_s


def body_velocity_to_paper(vx_fwd_m_s: float, vy_right_m_s: float) -> float:
    """A BODY_NED velocity setpoint -> the unicycle's forward speed (lateral part is dropped:
    a unicycle cannot move sideways)."""
    del vy_right_m_s
    return vx_fwd_m_s


def ned_velocity_to_body(v_north: float, v_east: float, yaw_rad: float) -> tuple[float, float]:
    """LOCAL_NED (v_north, v_east) -> body (forward, right) at heading yaw (cw from north)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * v_north + s * v_east, -s * v_north + c * v_east


def wire_pose(pose: np.ndarray) -> np.ndarray:
    """What an agent measures over MAVLink, for a batch of true paper-frame poses (N, 3).

    Goes the way the bytes go: paper -> NED -> float32 (LOCAL_POSITION_NED x, y; ATTITUDE yaw)
    -> float64 -> paper, with the same operations as ``paper_to_ned`` / ``ned_to_paper``, so
    that the reference simulation's wire model and a MAVLink agent see identical numbers.
    """
    out = np.empty_like(pose)
    out[:, 0] = pose[:, 0].astype(np.float32)  # x_paper = east = LOCAL_POSITION_NED.y
    out[:, 1] = pose[:, 1].astype(np.float32)  # y_paper = north = LOCAL_POSITION_NED.x
    yaw = wrap_angle(math.pi / 2.0 - pose[:, 2]).astype(np.float32).astype(np.float64)
    out[:, 2] = wrap_angle(math.pi / 2.0 - yaw)
    return out


def wire_command(u: np.ndarray) -> np.ndarray:
    """Commands (N, 2) (v m/s, w rad/s) as the vehicle receives them: float32 on the wire."""
    return u.astype(np.float32).astype(np.float64)
