"""The multicopter plant: the velocity loop of ArduCopter GUIDED / PX4 OFFBOARD, batched.

Frame: the paper's planar frame (x east, y north in metres, heading θ counter-clockwise from
east, radians); the ground velocity V = (v_east, v_north) and the wind w (air velocity) are
world-frame, m/s. Altitude is the autopilot's (sitl_sim.modes). This one implementation serves
the SITL (sitl_sim.guidance turns setpoints into the desired velocity v_des) and the reference
simulation (swarm_ctl.sim turns the agents' commands into v_des with ``body_to_world``).

One tick of length T, for a command held over the tick (v_des, yaw rate w_cmd):

    v_des ← v_des · min(1, v_max / ‖v_des‖)                         speed limit
    v_ss  = v_des + w τ / τ_d                                        steady state in wind
    V_lag = v_ss + (V(k) − v_ss) e^(−T/τ)                            first-order lag, exact
    a     = (V_lag − V(k)) / T                                       wanted acceleration
    a     ← A(k−1) + clip_‖·‖(a − A(k−1), j_max T)                   jerk limit
    a     ← clip_‖·‖(a, √(2 j_max ‖v_ss − V(k)‖))  if a points at v_ss  settle, no overshoot
    a     ← clip_‖·‖(a, a_max)                                       acceleration limit
    V(k+1) = V(k) + T a,  A(k) = a
    x(k+1) = x(k) + T V(k+1),  θ(k+1) = θ(k) + T clip(w_cmd, ±ω_max)

τ is the velocity loop's time constant (``velocity_lag_s``), τ_d the drag time constant
m / c_d (``drag_time_s``): dV/dt = (v_des − V)/τ + w/τ_d, so still air gives V → v_des and a
steady wind a steady ground-velocity error (τ/τ_d) w (a proportional velocity loop). With the
acceleration and jerk limits off (inf) V(k+1) is V_lag itself, the exact lag; the limits act on
the ground velocity's change (the autopilot's kinematic shaping), wind included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_common.model import wrap_angle

DEFAULT_LAG_S = 0.3  # velocity-loop time constant when the scenario gives none (s)
DRAG_TIME_S = 3.0  # drag time constant m / c_d (s): how hard the air pushes the airframe

__all__ = [
    "DEFAULT_LAG_S",
    "DRAG_TIME_S",
    "MulticopterParams",
    "MulticopterState",
    "body_to_world",
    "initial_state",
    "step",
    "wind_effect",
]


@dataclass(frozen=True)
class MulticopterParams:
    """The velocity loop and limits of one vehicle type (inf = no limit).

    velocity_lag_s τ (s, > 0); drag_time_s τ_d (s, > 0); max_speed_m_s on ‖v_des‖;
    max_accel_m_s2 and max_jerk_m_s3 on the horizontal ground velocity's change (norms);
    max_yaw_rate_rad_s on |w_cmd|.
    """

    velocity_lag_s: float = DEFAULT_LAG_S
    drag_time_s: float = DRAG_TIME_S
    max_speed_m_s: float = math.inf
    max_accel_m_s2: float = math.inf
    max_jerk_m_s3: float = math.inf
    max_yaw_rate_rad_s: float = math.inf

    def __post_init__(self) -> None:
        for name in ("velocity_lag_s", "drag_time_s", "max_speed_m_s", "max_accel_m_s2",
                     "max_jerk_m_s3", "max_yaw_rate_rad_s"):  # fmt: skip
            if not getattr(self, name) > 0.0:
                raise ValueError(f"multicopter {name} = {getattr(self, name)!r}: must be > 0")

    @classmethod
    def from_limits(cls, limits) -> MulticopterParams:
        """From a ``swarm_common.vehicle.VehicleLimits`` (velocity_lag_s 0 = DEFAULT_LAG_S: a
        multicopter always has a velocity loop)."""
        lag = limits.velocity_lag_s
        return cls(
            velocity_lag_s=lag if lag > 0.0 else DEFAULT_LAG_S,
            drag_time_s=limits.drag_time_s,
            max_speed_m_s=limits.max_speed_m_s,
            max_accel_m_s2=limits.max_accel_m_s2,
            max_jerk_m_s3=limits.max_jerk_m_s3,
            max_yaw_rate_rad_s=limits.max_yaw_rate_rad_s,
        )


@dataclass(frozen=True)
class MulticopterState:
    """Batched state: pose (N, 3) x_m, y_m, θ_rad (θ unwrapped); vel (N, 2) ground velocity
    (east, north) m/s; acc (N, 2) the acceleration of the last tick (m/s², for the jerk limit)."""

    pose: np.ndarray
    vel: np.ndarray
    acc: np.ndarray


def initial_state(pose: np.ndarray, vel: np.ndarray | None = None) -> MulticopterState:
    """Vehicles at the (N, 3) poses, at rest unless ``vel`` (N, 2) is given."""
    pose = np.array(pose, dtype=float, ndmin=2)
    n = pose.shape[0]
    v = np.zeros((n, 2)) if vel is None else np.array(vel, dtype=float).reshape(n, 2)
    return MulticopterState(pose=pose, vel=v, acc=np.zeros((n, 2)))


def body_to_world(
    v_fwd_m_s: np.ndarray, theta_rad: np.ndarray, v_right_m_s: np.ndarray | None = None
) -> np.ndarray:
    """A body velocity (forward, right) (N,) each at heading θ (N,) -> world (v_east, v_north)
    (N, 2), computed as an autopilot reads a MAV_FRAME_BODY_NED setpoint (vx forward, vy right):
    rotated by its NED yaw ψ = π/2 − θ (wrapped), east = v sin ψ + r cos ψ, north =
    v cos ψ − r sin ψ (right = 0 when not given)."""
    yaw = wrap_angle(np.pi / 2.0 - np.asarray(theta_rad, dtype=float))
    v = np.asarray(v_fwd_m_s, dtype=float)
    s, c = np.sin(yaw), np.cos(yaw)
    if v_right_m_s is None:
        return np.stack([s * v, c * v], axis=-1)
    r = np.asarray(v_right_m_s, dtype=float)
    return np.stack([s * v + c * r, c * v - s * r], axis=-1)


def _clip_norm(x: np.ndarray, limit: float) -> np.ndarray:
    """Rows of x (N, 2) scaled down to norm ≤ limit (inf: unchanged)."""
    if limit == math.inf:
        return x
    s = np.hypot(x[:, 0], x[:, 1])
    scale = np.where(s > limit, limit / np.where(s > 0.0, s, 1.0), 1.0)
    return x * scale[:, None]


def _settle(acc: np.ndarray, err: np.ndarray, jerk: float, dt_s: float) -> np.ndarray:
    """Rows of ``acc`` (N, 2) that point toward the velocity error ``err`` (N, 2) capped at
    the acceleration from which the jerk limit can still ramp it to zero by the time the
    error closes, so the velocity arrives without overshoot (ArduCopter's
    ``shape_vel_accel``: a square-root controller on the velocity error). Discrete: from
    a = n j T, ramping down by j T a tick covers T² j n(n+1)/2 of velocity, so
    a²/(2j) + a T/2 ≤ ‖err‖, a ≤ √((j T/2)² + 2 j ‖err‖) − j T/2 (√(2 j ‖err‖) as T → 0)."""
    e = np.hypot(err[:, 0], err[:, 1])
    a = np.hypot(acc[:, 0], acc[:, 1])
    half = 0.5 * jerk * dt_s
    cap = np.sqrt(half * half + 2.0 * jerk * e) - half
    toward = (acc[:, 0] * err[:, 0] + acc[:, 1] * err[:, 1]) > 0.0
    scale = np.where(toward & (a > cap), cap / np.where(a > 0.0, a, 1.0), 1.0)
    return acc * scale[:, None]


def step(
    state: MulticopterState,
    v_des: np.ndarray,
    w_cmd: np.ndarray,
    wind_m_s: np.ndarray,
    dt_s: float,
    p: MulticopterParams,
) -> MulticopterState:
    """One tick for all vehicles (module docstring): v_des (N, 2) world m/s, w_cmd (N,) rad/s
    (paper frame, ccw), wind_m_s (N, 2) world air velocity. Returns the state at k+1."""
    lag = p.velocity_lag_s
    decay = math.exp(-dt_s / lag)
    v_des = _clip_norm(np.asarray(v_des, dtype=float), p.max_speed_m_s)
    v_ss = v_des + np.asarray(wind_m_s, dtype=float) * lag / p.drag_time_s
    vel = v_ss + (state.vel - v_ss) * decay
    if p.max_accel_m_s2 == math.inf and p.max_jerk_m_s3 == math.inf:
        acc = (vel - state.vel) / dt_s
    else:
        acc = (vel - state.vel) / dt_s
        if p.max_jerk_m_s3 != math.inf:
            acc = state.acc + _clip_norm(acc - state.acc, p.max_jerk_m_s3 * dt_s)
            acc = _settle(acc, v_ss - state.vel, p.max_jerk_m_s3, dt_s)
        acc = _clip_norm(acc, p.max_accel_m_s2)
        vel = state.vel + dt_s * acc
    w = np.asarray(w_cmd, dtype=float)
    if p.max_yaw_rate_rad_s != math.inf:
        w = np.clip(w, -p.max_yaw_rate_rad_s, p.max_yaw_rate_rad_s)
    pose = np.empty_like(state.pose)
    pose[:, 0] = state.pose[:, 0] + dt_s * vel[:, 0]
    pose[:, 1] = state.pose[:, 1] + dt_s * vel[:, 1]
    pose[:, 2] = state.pose[:, 2] + dt_s * w
    return MulticopterState(pose=pose, vel=vel, acc=acc)


def wind_effect(
    wind_m_s: np.ndarray, theta_rad: np.ndarray, dt_s: float, p: MulticopterParams
) -> np.ndarray:
    """What the wind does to the ground velocity, in the paper's channels: the disturbance an
    observer of the velocity loop's output sees (swarm_ctl.core.observer, multicopter model).

    The step is linear in v_des and w, so V = V_cmd + V_w with V_w(k+1) = V_w(k) +
    (1 − e^(−T/τ)) ((τ/τ_d) w(k) − V_w(k)), V_w(0) = 0 (limits ignored). wind_m_s (S, N, 2)
    air velocity per step, theta_rad (S, N) headings. Returns (S, N, 3): V_w(k+1) along the
    heading θ(k), 0 on the yaw channel, and V_w(k+1) across it (left), m/s."""
    a = -math.expm1(-dt_s / p.velocity_lag_s)
    drive = np.asarray(wind_m_s, dtype=float) * p.velocity_lag_s / p.drag_time_s
    out = np.zeros((*drive.shape[:2], 3))
    vw = np.zeros(drive.shape[1:])
    for k in range(drive.shape[0]):
        vw = vw + a * (drive[k] - vw)
        c, s = np.cos(theta_rad[k]), np.sin(theta_rad[k])
        out[k, :, 0] = vw[:, 0] * c + vw[:, 1] * s
        out[k, :, 2] = vw[:, 1] * c - vw[:, 0] * s
    return out
