"""The optional high-fidelity frame (``frame = "rotorpy"``): a rigid-body quadrotor from rotorpy.

Needs the extra ``swarm-ctl[rotorpy]`` (``pip install rotorpy``); importing this module without
it raises ``ImportError`` naming the extra. Nothing else in the project imports rotorpy.

The vehicle is rotorpy's ``Multirotor`` with its Hummingbird parameters (0.5 kg quadrotor,
motor time constant 5 ms, rotor drag k_d and induced inflow k_z, parasitic body drag c_D;
``aero = True``), integrated by one fixed-step RK4 step per tick of its own equations of
motion (``RotorpyVehicle._integrate``), flown by rotorpy's own cascaded
``SE3Control`` (Lee, Leok & McClamroch's geometric controller: position/velocity PD on the
force, attitude PD on the moments, mixed into the four rotor speeds). It tracks the setpoint
the autopilot's guidance hands the plant (``sitl_sim.guidance.Guidance.mc_desired``: the
velocity setpoint or the position loop's velocity, clipped to the speed limit, and the yaw
rate): the reference position integrates the desired velocity (kept within ``LEASH_M`` of
the vehicle, as ArduCopter's position target and PX4's MPC_XY_ERR_MAX keep theirs), the
reference velocity is the desired one, the reference yaw integrates the yaw rate. So the
autopilot's velocity loop here is rotorpy's, not the first-order lag with the autopilot's
acceleration and jerk limits of the ``multicopter`` frame; the personality and guidance
layers are the same.

Frames: the paper's planar frame is rotorpy's world x (east), y (north) with z up; yaw about
z counter-clockwise from east is the paper's θ (kept unwrapped: the integral of the yaw rate).
Wind is the air velocity (east, north) m/s, acting through rotorpy's drag terms. Altitude
stays the SITL's (takeoff, climb and landing rules in ``sitl_sim.modes``): rotorpy's z tracks
it as its reference.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.hummingbird_params import quad_params as _PARAMS
    from rotorpy.vehicles.multirotor import Multirotor
except ImportError as exc:  # pragma: no cover - exercised where rotorpy is absent
    raise ImportError(
        "frame = 'rotorpy' needs the optional extra: pip install 'swarm-ctl[rotorpy]'"
    ) from exc

LEASH_M = 2.0  # the reference position stays within this of the vehicle (m)
_G = 9.81  # rotorpy's gravity (m/s²)
_ZERO3 = np.zeros(3)


class RotorpyVehicle:
    """One rotorpy quadrotor and its SE3 controller, stepped one tick at a time.

    ``pose`` (x east m, y north m, θ rad ccw from east), ``vel`` (v_east, v_north m/s) and
    ``alt_m`` (m above home) set the initial state: level, at hover, yaw rate 0.
    """

    def __init__(self, pose: tuple[float, float, float], vel: tuple[float, float], alt_m: float):
        hover = math.sqrt(_PARAMS["mass"] * _G / (_PARAMS["num_rotors"] * _PARAMS["k_eta"]))
        x, y, th = pose
        self.theta = th
        self.state: dict[str, Any] = {
            "x": np.array([x, y, alt_m]),
            "v": np.array([vel[0], vel[1], 0.0]),
            "q": np.array([0.0, 0.0, math.sin(th / 2.0), math.cos(th / 2.0)]),
            "w": np.zeros(3),
            "wind": np.zeros(3),
            "rotor_speeds": np.full(_PARAMS["num_rotors"], hover),
        }
        self.body = Multirotor(_PARAMS, self.state, aero=True, integrator_kwargs={"method": "RK23"})
        self.control = SE3Control(_PARAMS)
        self.ref = np.array([x, y])
        self.yaw_ref = th
        self.t_s = 0.0

    def _integrate(self, state: dict[str, Any], control: dict[str, Any], dt_s: float):
        """One classical RK4 step of rotorpy's own equations of motion (``Multirotor``'s
        ``_s_dot_fn``, the function its ``step`` hands scipy's ``solve_ivp``) with the rotor
        speed command held over the tick, as ``Multirotor.step`` holds it. Fixed-step RK4 at
        5 ms stays within 2e-4 m/s of ``solve_ivp`` (RK23) through a 2 m/s step in wind, at half
        its cost (bench/bench_rotorpy.py)."""
        body = self.body
        cmd = np.clip(
            body.get_cmd_motor_speeds(state, control), body.rotor_speed_min, body.rotor_speed_max
        )
        s = Multirotor._pack_state(state)
        k1 = body._s_dot_fn(0.0, s, cmd)
        k2 = body._s_dot_fn(0.0, s + 0.5 * dt_s * k1, cmd)
        k3 = body._s_dot_fn(0.0, s + 0.5 * dt_s * k2, cmd)
        k4 = body._s_dot_fn(0.0, s + dt_s * k3, cmd)
        out = Multirotor._unpack_state(s + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4))
        out["q"] = out["q"] / np.linalg.norm(out["q"])
        return out

    def step(
        self,
        v_des: tuple[float, float],
        w_rad_s: float,
        alt_m: float,
        climb_m_s: float,
        wind_m_s: tuple[float, float],
        dt_s: float,
    ) -> tuple[tuple[float, float, float], tuple[float, float]]:
        """One tick: desired (v_east, v_north) m/s and yaw rate w (rad/s, ccw), the SITL's
        altitude and climb (m, m/s up), the air velocity (east, north) m/s -> the new
        (x, y, θ) and ground velocity (v_east, v_north)."""
        s = self.state
        vd = np.array(v_des, dtype=float)
        self.ref = self.ref + vd * dt_s
        err = self.ref - s["x"][:2]
        dist = float(np.hypot(err[0], err[1]))
        if dist > LEASH_M:
            self.ref = s["x"][:2] + err * (LEASH_M / dist)
        self.yaw_ref += w_rad_s * dt_s
        flat = {
            "x": np.array([self.ref[0], self.ref[1], alt_m]),
            "x_dot": np.array([vd[0], vd[1], climb_m_s]),
            "x_ddot": _ZERO3,
            "x_dddot": _ZERO3,
            "x_ddddot": _ZERO3,
            "yaw": self.yaw_ref,
            "yaw_dot": w_rad_s,
        }
        s["wind"] = np.array([wind_m_s[0], wind_m_s[1], 0.0])
        u = self.control.update(self.t_s, s, flat)
        s = self._integrate(s, u, dt_s)
        self.state = s
        self.t_s += dt_s
        qx, qy, qz, qw = s["q"]
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        self.theta += math.remainder(yaw - self.theta, 2.0 * math.pi)  # unwrapped
        return (float(s["x"][0]), float(s["x"][1]), self.theta), (
            float(s["v"][0]),
            float(s["v"][1]),
        )
