"""The multicopter plant's limits as each autopilot's parameters (data, one table each).

What a client's velocity setpoint meets in ArduCopter GUIDED and in PX4 OFFBOARD: a maximum
horizontal speed, acceleration and jerk, a maximum yaw rate, and the velocity loop's response,
which the plant models as a first-order lag of time constant τ (``VehicleLimits``, the
multicopter frame). Each limit follows the parameters the autopilot reads for it, by one of
four rules (``LimitRule.rule``):

- ``scale``     field = p · scale
- ``zero_off``  field = p · scale, and p ≤ 0 means no limit (inf), as ArduCopter's
                ATC_RATE_Y_MAX = 0
- ``tilt``      field = g · tan(p°): the horizontal acceleration a tilt limit allows at hover
                thrust (PX4's MPC_TILTMAX_AIR bounds the thrust vector, and so the acceleration,
                of every velocity-controlled mode)
- ``lag_pd``    field = (1 + K_D) / K_P for params (K_P, K_D): a velocity loop
                a = K_P (v_sp − v) − K_D dv/dt (derivative on the measurement, PX4's
                PositionControl::_velocityControl) realised at once gives
                (1 + K_D) dv/dt = K_P (v_sp − v), a first-order lag of τ = (1 + K_D)/K_P;
                PX4's defaults 1.8 and 0.2 give τ = 0.667 s (the integrator, 0.4, is slower and
                left out).

ArduCopter (GUIDED velocity, ``ModeGuided::velaccel_control_run``): the setpoint is shaped by
``AC_PosControl::input_vel_accel_NE`` with the acceleration limit WPNAV_ACCEL and the jerk limit
PSC_JERK_XY, and the shaped velocity *and* acceleration are fed forward, so the velocity PID
(PSC_VELXY_P/I/D) only corrects what the attitude loop has not yet delivered: the achieved
velocity trails the shaped one by the attitude input time constant ATC_INPUT_TC (0.15 s), which
is τ here. No parameter limits the speed of a GUIDED velocity setpoint (WPNAV_SPEED is the
cruise speed of position targets, missions and RTL), so ``max_speed_m_s`` stays an airframe
limit of the scenario there. The yaw rate of a yaw-rate setpoint is limited by ATC_RATE_Y_MAX
(0 = none).

PX4 (OFFBOARD, v1.14+: the trajectory setpoint goes to the position controller unsmoothed):
speed MPC_XY_VEL_MAX, acceleration by the tilt limit MPC_TILTMAX_AIR, no jerk limit, τ from
MPC_XY_VEL_P_ACC / MPC_XY_VEL_D_ACC, yaw rate MC_YAWRATE_MAX. MPC_ACC_HOR_MAX, MPC_JERK_MAX
(Position mode) are carried with their defaults.

Autonomous modes (``AUTO_RULES``, in the behaviours ``AUTO_BEHAVIOURS``) shape with their own
limits: PX4's FlightTaskAuto (missions, RTL, takeoff, AUTO.LOITER, land) with MPC_ACC_HOR and
MPC_JERK_AUTO; ArduCopter's AUTO and RTL (AC_WPNav's S-curves) with WPNAV_ACCEL and
WPNAV_JERK.

Every default, its type, unit and the source file and line it comes from is in docs/sitl.md.
A scenario's ``[vehicle]`` limits set these parameters (``params_for_limits``): what a
scenario gives shows up as the parameter's value, and PARAM_SET changes the plant from the next
tick (``limits_from_params``). A field left at ``VehicleLimits()``'s default is "not given"
and the autopilot's default applies. Parameter types are MAV_PARAM_TYPE names without the
prefix (``REAL32``, ``INT8``, ...); the SITL turns them into numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from swarm_common.vehicle import VehicleLimits

GRAVITY_M_S2 = 9.80665  # PX4's CONSTANTS_ONE_G and ArduPilot's GRAVITY_MSS

__all__ = [
    "AUTO_BEHAVIOURS",
    "AUTO_RULES",
    "LIMIT_RULES",
    "PLANT_PARAMS",
    "LimitRule",
    "limits_from_params",
    "params_for_limits",
]


@dataclass(frozen=True)
class LimitRule:
    """How ``VehicleLimits.<field>`` follows parameters (see the module docstring)."""

    field: str
    params: tuple[str, ...]
    rule: str  # "scale" | "zero_off" | "tilt" | "lag_pd"
    scale: float = 1.0

    def value(self, p: dict[str, float]) -> float:
        """The limit (SI units: m/s, m/s², m/s³, rad/s, s) from parameter values ``p``."""
        x = p[self.params[0]]
        if self.rule == "scale":
            return x * self.scale
        if self.rule == "zero_off":
            return x * self.scale if x > 0.0 else math.inf
        if self.rule == "tilt":
            return GRAVITY_M_S2 * math.tan(math.radians(min(max(x, 0.0), 89.0)))
        if self.rule == "lag_pd":
            return (1.0 + p[self.params[1]]) / x if x > 0.0 else math.inf
        raise ValueError(f"unknown limit rule {self.rule!r}")

    def params_for(self, value: float, p: dict[str, float]) -> dict[str, float]:
        """The parameter values that make the limit ``value`` (the others in ``p`` kept)."""
        name = self.params[0]
        if self.rule == "scale":
            return {name: value / self.scale}
        if self.rule == "zero_off":
            return {name: 0.0 if math.isinf(value) else value / self.scale}
        if self.rule == "tilt":
            return {name: math.degrees(math.atan(value / GRAVITY_M_S2))}
        if self.rule == "lag_pd":
            return {name: (1.0 + p[self.params[1]]) / value}
        raise ValueError(f"unknown limit rule {self.rule!r}")


# name -> (default, MAV_PARAM_TYPE name, unit); sources in docs/sitl.md
PLANT_PARAMS: dict[str, dict[str, tuple[float, str, str]]] = {
    "ardupilot": {
        "WPNAV_ACCEL": (250.0, "REAL32", "cm/s/s"),
        "PSC_JERK_XY": (5.0, "REAL32", "m/s/s/s"),
        "WPNAV_JERK": (1.0, "REAL32", "m/s/s/s"),
        "PSC_POSXY_P": (1.0, "REAL32", "1/s"),
        "PSC_VELXY_P": (2.0, "REAL32", "1/s"),
        "PSC_VELXY_I": (1.0, "REAL32", "1/s/s"),
        "PSC_VELXY_D": (0.5, "REAL32", ""),
        "ATC_INPUT_TC": (0.15, "REAL32", "s"),
        "ATC_RATE_Y_MAX": (0.0, "REAL32", "deg/s"),
        "ATC_ACCEL_Y_MAX": (27000.0, "REAL32", "cdeg/s/s"),
    },
    "px4": {
        "MPC_XY_VEL_MAX": (12.0, "REAL32", "m/s"),
        "MPC_TILTMAX_AIR": (45.0, "REAL32", "deg"),
        "MPC_XY_P": (0.95, "REAL32", "1/s"),
        "MPC_XY_VEL_P_ACC": (1.8, "REAL32", "1/s"),
        "MPC_XY_VEL_I_ACC": (0.4, "REAL32", "1/s/s"),
        "MPC_XY_VEL_D_ACC": (0.2, "REAL32", ""),
        "MPC_ACC_HOR": (3.0, "REAL32", "m/s^2"),
        "MPC_ACC_HOR_MAX": (5.0, "REAL32", "m/s^2"),
        "MPC_JERK_AUTO": (4.0, "REAL32", "m/s^3"),
        "MPC_JERK_MAX": (8.0, "REAL32", "m/s^3"),
        "MC_YAWRATE_MAX": (200.0, "REAL32", "deg/s"),
    },
}

LIMIT_RULES: dict[str, tuple[LimitRule, ...]] = {
    "ardupilot": (
        LimitRule("max_accel_m_s2", ("WPNAV_ACCEL",), "scale", 0.01),
        LimitRule("max_jerk_m_s3", ("PSC_JERK_XY",), "scale"),
        LimitRule("max_yaw_rate_rad_s", ("ATC_RATE_Y_MAX",), "zero_off", math.radians(1.0)),
        LimitRule("velocity_lag_s", ("ATC_INPUT_TC",), "scale"),
    ),
    "px4": (
        LimitRule("max_speed_m_s", ("MPC_XY_VEL_MAX",), "scale"),
        LimitRule("max_accel_m_s2", ("MPC_TILTMAX_AIR",), "tilt"),
        LimitRule("max_yaw_rate_rad_s", ("MC_YAWRATE_MAX",), "scale", math.radians(1.0)),
        LimitRule("velocity_lag_s", ("MPC_XY_VEL_P_ACC", "MPC_XY_VEL_D_ACC"), "lag_pd"),
    ),
}

# the autonomous modes (missions, RTL; PX4 also takeoff, hold and land: FlightTaskAuto) shape
# with their own limits: these rules replace the setpoint rules above there
AUTO_RULES: dict[str, tuple[LimitRule, ...]] = {
    "ardupilot": (LimitRule("max_jerk_m_s3", ("WPNAV_JERK",), "scale"),),  # AC_WPNav S-curves
    "px4": (
        LimitRule("max_accel_m_s2", ("MPC_ACC_HOR",), "scale"),
        LimitRule("max_jerk_m_s3", ("MPC_JERK_AUTO",), "scale"),
    ),
}
AUTO_BEHAVIOURS: dict[str, frozenset[str]] = {  # sitl_sim.personality behaviours
    "ardupilot": frozenset({"mission", "rtl"}),
    "px4": frozenset({"mission", "rtl", "takeoff", "hold", "land"}),
}

_FIELDS = frozenset(f.name for f in fields(VehicleLimits))
_NOT_GIVEN = VehicleLimits()


def _rules(personality: str, auto: bool = False) -> tuple[LimitRule, ...]:
    rules = {r.field: r for r in LIMIT_RULES[personality]}
    if auto:
        rules.update({r.field: r for r in AUTO_RULES[personality]})
    return tuple(r for r in rules.values() if r.field in _FIELDS)


def default_params(personality: str) -> dict[str, float]:
    """The plant parameters of ``personality`` at their autopilot defaults."""
    return {n: v for n, (v, _, _) in PLANT_PARAMS[personality].items()}


def params_for_limits(personality: str, limits: VehicleLimits) -> dict[str, float]:
    """The plant parameters with the scenario's limits written in: each field of ``limits``
    that differs from ``VehicleLimits()`` sets the parameter(s) of its rule."""
    p = default_params(personality)
    for r in _rules(personality):
        value = getattr(limits, r.field)
        if value != getattr(_NOT_GIVEN, r.field):
            p.update(r.params_for(value, p))
    return p


def limits_from_params(
    personality: str, params: dict[str, float], airframe: VehicleLimits, auto: bool = False
) -> VehicleLimits:
    """The limits the plant flies: ``airframe`` (the scenario's) with every field that has a
    rule taken from the parameters instead; ``auto``: in an autonomous mode (AUTO_RULES)."""
    return replace(airframe, **{r.field: r.value(params) for r in _rules(personality, auto)})


def resolve_limits(personality: str, limits: VehicleLimits) -> VehicleLimits:
    """What a multicopter of ``personality`` flies at boot with the scenario's ``limits``
    (the SITL and the reference simulation both use this)."""
    return limits_from_params(personality, params_for_limits(personality, limits), limits)
