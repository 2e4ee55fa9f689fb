"""The plant: the paper's discrete unicycle (5)/(6), batched over vehicles.

Frame: the paper's planar frame (ENU-like): x east and y north in metres, heading θ in
radians counter-clockwise from +x. The command u = (v, w) is forward speed along the
heading (m/s) and yaw rate (rad/s); the disturbance d enters the same input channels, as in
(5): X(k+1) = X(k) + T Λ(θ(k)) (u(k) + d(k)).

Optional actuator realism (per scenario): saturation of the commanded speed and yaw rate, and
a first-order lag of the achieved (v, w) behind the command. With no limits and no lag the
step is exactly (5). The state is a value; nothing here keeps hidden state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_common.model import lambda_matrix, unicycle_step

__all__ = [
    "PERSONALITIES",
    "VEHICLE_FRAMES",
    "VehicleLimits",
    "VehicleState",
    "initial_state",
    "lambda_matrix",
    "saturate",
    "step",
]


PERSONALITIES = ("ardupilot", "px4")  # autopilot emulations (and what a link expects of one)
# how a simulated vehicle moves: "unicycle" is the paper's plant (5) (body-forward speed and yaw
# rate only, wind in the input channels); "multicopter" is what ArduCopter GUIDED / PX4
# OFFBOARD give a client (velocity in x, y, z, yaw, position targets; wind as air velocity);
# "rotorpy" is the same autopilot flying a rigid-body quadrotor (swarm_common.rotorpy_plant,
# the optional extra swarm-ctl[rotorpy])
VEHICLE_FRAMES = ("unicycle", "multicopter", "rotorpy")


@dataclass(frozen=True)
class VehicleLimits:
    """Actuator limits of one vehicle type.

    max_speed_m_s / max_yaw_rate_rad_s saturate the *command* symmetrically (inf = none);
    velocity_lag_s is the time constant of a first-order lag of the achieved (v, w) behind
    the saturated command (0 = no lag, the paper's model). The multicopter frame reads these
    and three more (swarm_common.multicopter.MulticopterParams.from_limits: there lag 0 means
    its default 0.3 s): max_accel_m_s2 and max_jerk_m_s3 on the ground velocity's change
    (inf = none) and the drag time constant drag_time_s through which wind acts (s); the
    unicycle step ignores those three.
    """

    max_speed_m_s: float = math.inf
    max_yaw_rate_rad_s: float = math.inf
    velocity_lag_s: float = 0.0
    max_accel_m_s2: float = math.inf
    max_jerk_m_s3: float = math.inf
    drag_time_s: float = 3.0

    @property
    def is_ideal(self) -> bool:
        """True when the step reduces exactly to the paper's model (5)."""
        return (
            math.isinf(self.max_speed_m_s)
            and math.isinf(self.max_yaw_rate_rad_s)
            and self.velocity_lag_s == 0.0
        )


@dataclass(frozen=True)
class VehicleState:
    """Batched plant state.

    pose: (N, 3) x_m, y_m, theta_rad (theta unwrapped: it is the integral of w).
    vel:  (N, 2) achieved (v_m_s, w_rad_s) of the last step, before the disturbance.
    """

    pose: np.ndarray
    vel: np.ndarray


def initial_state(pose: np.ndarray) -> VehicleState:
    """Vehicles at rest at the given (N, 3) poses."""
    pose = np.array(pose, dtype=float, ndmin=2)
    return VehicleState(pose=pose, vel=np.zeros((pose.shape[0], 2)))


def saturate(u: np.ndarray, limits: VehicleLimits) -> np.ndarray:
    """Clip (v, w) commands to the vehicle's limits; NaN commands become 0 (stop)."""
    u = np.nan_to_num(np.asarray(u, dtype=float), nan=0.0)
    if limits.is_ideal:
        return u
    lim = np.array([limits.max_speed_m_s, limits.max_yaw_rate_rad_s])
    return np.clip(u, -lim, lim)


def step(
    state: VehicleState,
    u: np.ndarray,
    d: np.ndarray,
    dt_s: float,
    limits: VehicleLimits | None = None,
) -> VehicleState:
    """Advance all vehicles one period.

    u: (N, 2) commanded (v, w); d: (N, 2) disturbance in the same channels (m/s, rad/s).
    Returns the state at k+1. Uses the heading at k (forward Euler, as the paper).
    """
    limits = limits or VehicleLimits()
    if limits.is_ideal:
        vel = np.asarray(u, dtype=float)
    else:
        cmd = saturate(u, limits)
        if limits.velocity_lag_s > 0.0:
            a = -math.expm1(-dt_s / limits.velocity_lag_s)
            vel = state.vel + a * (cmd - state.vel)
        else:
            vel = cmd
    pose = unicycle_step(state.pose, vel + d, dt_s)
    return VehicleState(pose=pose, vel=vel)
