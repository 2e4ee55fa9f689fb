"""One simulated autopilot: socket-free MAVLink handling, modes, failsafes and telemetry.

``SimVehicle.handle(data, link) -> list[bytes]`` takes one datagram and returns the reply
frames for the same link; ``SimVehicle.telemetry(link) -> list[bytes]`` returns the streamed
messages due at the simulator's current tick (streams run on simulated time). The plant state
itself lives in the simulator (``SitlCore``), batched over vehicles, and is integrated by
``swarm_common.vehicle.step``; this class decides the command and disturbance each tick and keeps
the autopilot's state (mode, arming, altitude, timeouts).

Frames. A vehicle flies one of two frames (``VehicleConfig.frame``): ``multicopter`` (the
default: what ArduCopter GUIDED / PX4 OFFBOARD give a client, sitl_sim.multicopter; the
setpoint rules are in sitl_sim.guidance) or ``unicycle`` (the paper's plant (5), exact, for the
paper's scenarios; the rules below).

Unicycle velocity setpoints (SET_POSITION_TARGET_LOCAL_NED). Accepted type_masks: position and
acceleration ignored, yaw angle ignored, velocity used; yaw rate used unless its ignore bit
(2048) is set (then w = 0). So 1479 (0x05C7, velocity + yaw rate) and 3527 (velocity only).
Frames: LOCAL_NED (1) and BODY_NED (8) on both personalities, plus LOCAL_OFFSET_NED (7) and
BODY_OFFSET_NED (9) on ArduPilot. The unicycle's command is v = vx for body frames and, for
local frames, the forward component of (vn, ve) at the vehicle's current heading (the
lateral part is dropped: a unicycle cannot move sideways); w = −yaw_rate; vz drives the
altitude. Position, acceleration or yaw-angle targets, other frames and non-finite values are
dropped and counted (this SITL models velocity control only). In lock-step, once the current
tick is answered by a setpoint stamped for it, setpoints with any other stamp are dropped
until the tick advances (``sp_late_stale``): a replayed or duplicated old frame cannot override
the answer. Command parameters that are NaN or ±inf never raise: they are refused with the
personality's result (ArduPilot and PX4 compare floats, so a non-finite value simply matches
nothing).

Parameters (PARAM_SET / PARAM_REQUEST_*): each personality's typed set (sitl_sim.personality,
encoding in sitl_sim.handlers). Wind at run time: SIM_WIND_TYPE (-1 = the scenario's wind,
0 none, 1 paper, 2 paper_alt, 3 constant, 4 gust, 5 turbulence), SIM_WIND_D1 / SIM_WIND_D2
(mean of channel 1, 2), SIM_WIND_A1 / _A2 (gust amplitude), SIM_WIND_F1 / _F2 (gust frequency,
Hz), SIM_WIND_T1 / _T2 (turbulence sigma), SIM_WIND_TLEN (turbulence scale length, m),
SIM_WIND_SEED (turbulence seed; vehicle i draws the stream (seed, i)). Any SIM_WIND_* change
rebuilds the vehicle's wind from these values (the wind index k keeps counting). The channels
are the paper's (d1 m/s along the heading, d2 rad/s on the yaw rate) in the unicycle frame and
the world-frame air velocity (east, north) in m/s in the multicopter frame (docs/sitl.md).
SIM_LOCKSTEP: this vehicle's client holds the clock (sitl_sim.core). The multicopter's limits
(speed, acceleration, jerk, yaw rate, velocity-loop lag) follow each autopilot's own parameters
(WPNAV_ACCEL, PSC_JERK_XY, ATC_RATE_Y_MAX, ATC_INPUT_TC; MPC_XY_VEL_MAX, MPC_TILTMAX_AIR,
MC_YAWRATE_MAX, MPC_XY_VEL_P_ACC / _D_ACC: swarm_common.autopilot_limits); the scenario's
limits are written into them at boot, and a PARAM_SET acts from the next tick.

Module layout (one seam each): ``streams`` (what is streamed when), ``handlers`` (MAVLink
message handlers: setpoints, parameters, streams, time, signing), ``commands`` (COMMAND_LONG /
COMMAND_INT, SET_MODE), ``modes`` (mode / arming state machine, takeoff, failsafes, vertical
motion), ``guidance`` (setpoints, targets, the motion of both frames), ``multicopter`` (its
pure model), ``mission`` (mission microservice, AUTO), ``telemetry`` (message builders),
``maintenance`` (reboot, calibration, banner, home, RC), ``personality`` (what differs
between ArduCopter and PX4, as data; its parameter tables: ``param_tables``); this module holds the
vehicle's state and its per-tick plan.
"""

from __future__ import annotations

from collections import Counter, deque
from typing import TYPE_CHECKING

from sitl_sim.commands import COMMAND_HANDLERS, Commands
from sitl_sim.config import SitlConfig, VehicleConfig
from sitl_sim.fence import Fence
from sitl_sim.guidance import Guidance
from sitl_sim.handlers import HANDLERS as _BASE_HANDLERS
from sitl_sim.handlers import PARAM_PCK, Handlers, vehicle_wind
from sitl_sim.maintenance import MAINTENANCE_HANDLERS, Maintenance
from sitl_sim.mav import Channel, M
from sitl_sim.mavftp import FtpServer
from sitl_sim.mission import MISSION_HANDLERS, Missions
from sitl_sim.modes import ModeMachine
from sitl_sim.personality import PERSONALITY
from sitl_sim.streams import Streams
from sitl_sim.telemetry import SAMPLE_STREAMS, Telemetry
from swarm_common.autopilot_limits import (
    AUTO_BEHAVIOURS,
    PLANT_PARAMS,
    limits_from_params,
    params_for_limits,
)
from swarm_common.multicopter import MulticopterParams

if TYPE_CHECKING:
    from sitl_sim.core import SitlCore
    from sitl_sim.handlers import Handler
    from swarm_common.rotorpy_plant import RotorpyVehicle
    from swarm_common.vehicle import VehicleLimits

# what the planar position does this tick: frozen (landed), the unicycle plant, hold in
# place, translate toward a target (unicycle RTL / mission), the multicopter frame
FROZEN, PLANT, HOLD, RTL, MULTICOPTER = 0, 1, 2, 3, 4
IN_PHASE = frozenset({*SAMPLE_STREAMS, "POSITION_TARGET_LOCAL_NED"})
HANDLERS: dict[str, Handler] = {
    **_BASE_HANDLERS,
    **COMMAND_HANDLERS,
    **MISSION_HANDLERS,
    **MAINTENANCE_HANDLERS,
}


class SimVehicle(
    Handlers, Commands, ModeMachine, Guidance, Missions, Telemetry, Fence, Maintenance
):
    """Vehicle ``index`` (sysid index + 1, compid 1) of a SitlCore."""

    def __init__(self, index: int, vcfg: VehicleConfig, cfg: SitlConfig, sim: SitlCore) -> None:
        self.index = index
        self.sysid = index + 1
        self.compid = 1
        self.cfg = cfg
        self.vcfg = vcfg
        self.sim = sim
        self.p = PERSONALITY[vcfg.personality]
        # the multicopter's guidance flies both multicopter frames; "rotorpy" swaps the plant
        self.multicopter = vcfg.frame in ("multicopter", "rotorpy")
        self.rigid_body_frame = vcfg.frame == "rotorpy"
        self.rigid_body: RotorpyVehicle | None = None  # frame "rotorpy", while airborne
        self.rigid_body_tick = -1  # the last tick it flew
        self.mc_params = MulticopterParams.from_limits(vcfg.limits)  # (refresh_limits)
        self.auto_limits, self.mc_auto_params = vcfg.limits, self.mc_params
        self.auto_behaviours: frozenset[str] = (
            AUTO_BEHAVIOURS[vcfg.personality] if self.multicopter else frozenset()
        )
        # signing: the API link uses this vehicle's own key (else the fleet key); the shared
        # GCS link always the fleet key (its datagrams are parsed before the target is known)
        allow = cfg.signing_allow_unsigned
        api_key = vcfg.api_signing_key(cfg.signing_key)
        self.channels = {
            "api": Channel(self.sysid, self.compid, api_key, allow, link_id=0),
            "gcs": Channel(self.sysid, self.compid, cfg.signing_key, allow, link_id=1),
        }
        # the slow streams of vehicle i i ticks after vehicle 0's (Streams), the sample and
        # the setpoint report in phase across the fleet (one lock-step tick for all)
        phase = index * round(cfg.dt_s * 1e6)
        self.streams = {
            "api": Streams(self.p.stream_hz_api, phase, IN_PHASE),
            "gcs": Streams(self.p.stream_hz_gcs, phase, IN_PHASE),
        }
        self.outbox: dict[str, list] = {"api": [], "gcs": []}  # STATUSTEXT for every link
        self.params: dict[str, float] = {n: v for n, (v, _) in self.p.params.items()}
        self.param_types: dict[str, int] = {n: t for n, (_, t) in self.p.params.items()}
        self.params[self.p.sysid_param] = float(self.sysid)
        if self.multicopter:  # the scenario's limits are these parameters' values
            self.params.update(params_for_limits(vcfg.personality, vcfg.limits))
        for name, value in vcfg.params:  # the scenario's boot parameters (validated names)
            self.params[name] = float(value)
        self.plant_params = frozenset(PLANT_PARAMS[vcfg.personality])
        self.limits = vcfg.limits  # what the plant flies (refresh_limits)
        self.refresh_limits()
        self.lockstep = vcfg.opted_into_lockstep(cfg.clock)  # the client's lock-step contract
        self.params["SIM_LOCKSTEP"] = 1.0 if self.lockstep else 0.0
        self.param_names = list(self.params)
        self.param_index = {n: i for i, n in enumerate(self.param_names)}
        self.wind = vehicle_wind(vcfg.wind, index, cfg.dt_s)
        self.counters: Counter = Counter()
        self._rx_dropped: Counter = Counter()
        self.tlog = None  # set by the simulator: object with write(raw: bytes)
        # autopilot state
        self.mode = self.p.boot_mode
        self.armed = False
        self.alt_m = 0.0
        self.alt_target_m = 0.0
        self.climb_m_s = 0.0
        self.energy_mah = 0.0  # battery charge used
        self.in_air = False
        self.takeoff_active = False
        self.vel_ctrl = False  # under setpoint control (GUIDED setpoints / OFFBOARD)
        self.rtl_landing = False
        self.cmd = (0.0, 0.0)  # unicycle: (v m/s, w rad/s) being flown
        self.cmd_climb = 0.0  # m/s up
        # the velocity setpoint the plant flew over the last step (v m/s, w rad/s, climb m/s
        # up), None if that step was not flown by a velocity setpoint: POSITION_TARGET_LOCAL_NED
        self.flown: tuple[float, float, float] | None = None
        self.sp = None  # unicycle: latest decoded setpoint (v, w, climb)
        self.last_sp_us: int | None = None
        self.sp_times: deque[int] = deque(maxlen=8)
        self.answered_tick = -1
        self.misses = 0
        self.dropped = False
        self.epoch_tick: int | None = None
        self.last_k = -1
        self.launch_xy = (float(vcfg.pose[0]), float(vcfg.pose[1]))
        self.origin = cfg.home()
        self.home_alt_m = self.origin[2]
        self.init_guidance()
        self.init_missions()
        self.init_fence()
        self.init_maintenance()
        self.ftp = FtpServer(self._ftp_file, lambda: [PARAM_PCK])  # personality.mavftp

    def refresh_limits(self) -> None:
        """The multicopter's limits follow its parameters (swarm_common.autopilot_limits);
        the unicycle flies the scenario's limits as the paper's plant (no parameter acts)."""
        if self.multicopter:
            pers, p, air = self.vcfg.personality, self.params, self.vcfg.limits
            self.limits = limits_from_params(pers, p, air)
            self.auto_limits = limits_from_params(pers, p, air, auto=True)
            self.mc_params = MulticopterParams.from_limits(self.limits)
            self.mc_auto_params = MulticopterParams.from_limits(self.auto_limits)

    def plant_limits(self) -> tuple[VehicleLimits, MulticopterParams]:
        """The limits (and plant parameters) of the current behaviour: an autonomous mode's
        own (swarm_common.autopilot_limits.AUTO_RULES), else the setpoint control's."""
        if self.behaviour in self.auto_behaviours:
            return self.auto_limits, self.mc_auto_params
        return self.limits, self.mc_params

    # ------------------------------------------------------------------ state queries
    @property
    def behaviour(self) -> str:
        return self.p.behaviour[self.mode]

    @property
    def velocity_controlled(self) -> bool:
        """Armed, airborne and flown by setpoints (GUIDED setpoints / OFFBOARD)."""
        if not (self.armed and self.in_air):
            return False
        b = self.behaviour
        return b == "offboard" or (b == "guided" and self.vel_ctrl)

    @property
    def gated(self) -> bool:
        """The lock-step clock waits for this vehicle's setpoint (its client opted in)."""
        return self.lockstep and self.velocity_controlled and not self.dropped

    def _now_us(self) -> int:
        return self.sim.t_us

    # ------------------------------------------------------------------ input
    def handle(self, data: bytes, link: str = "api") -> list[bytes]:
        """One datagram in, reply frames (same link) out. Never raises on bad input."""
        res = self.channels[link].parse(data, self._rx_dropped)
        if res.dropped:
            for reason, n in res.dropped.items():
                self.counters[f"rx_{reason}"] += n
            res.dropped.clear()
        out: list[bytes] = []
        if res.raws is None:
            for m in res.messages:
                out.extend(self.handle_message(m, link))
        else:  # some came off the fast path (sitl_sim.mav): their frames are in raws
            for m, raw in zip(res.messages, res.raws, strict=True):
                out.extend(self.handle_message(m, link, raw))
        return out

    def handle_message(self, m, link: str = "api", raw: bytes | None = None) -> list[bytes]:
        """One decoded message (already signature-checked) -> reply frames. ``raw``: its
        frame's bytes, if ``m`` has no ``get_msgbuf()`` (a fast-path message)."""
        if self.tlog is not None:
            self.tlog.write(link, raw if raw is not None else bytes(m.get_msgbuf()))
        self.counters["rx_messages"] += 1
        tgt = getattr(m, "target_system", None)
        if tgt is not None and tgt not in (0, self.sysid):
            self.counters["rx_wrong_target"] += 1
            return []
        tcomp = getattr(m, "target_component", None)
        if tcomp is not None and tcomp not in (0, self.compid):
            self.counters["rx_wrong_target"] += 1
            return []
        handler = HANDLERS.get(m.get_type())
        if handler is None:
            self.counters["rx_ignored"] += 1
            return []
        try:
            replies = handler(self, m, link)
        except Exception:  # a message we cannot interpret must not take the simulator down
            self.counters["rx_handler_error"] += 1
            return []
        out = []
        if self.outbox[link]:  # STATUSTEXT raised by this message: before its answer, as
            out = [self._pack(link, t) for t in self.outbox[link]]  # ArduPilot sends them
            self.outbox[link].clear()
        out.extend(self._pack(link, r) for r in replies)
        return out

    def _pack(self, link: str, msg) -> bytes:
        buf = self.channels[link].pack(msg)
        if self.tlog is not None:
            self.tlog.write(link, buf)
        return buf

    def say(self, severity: int, key: str, **kw) -> None:
        """Queue the personality's STATUSTEXT ``key`` for every link (nothing if it has none)."""
        fmt = self.p.texts.get(key, "")
        if fmt:
            self.say_text(severity, fmt.format(**kw))

    def say_text(self, severity: int, text: str) -> None:
        """Queue STATUSTEXT ``text`` (cut to MAVLink's 50 characters) for every link."""
        text = text[:50]
        for box in self.outbox.values():
            if len(box) < 16:  # a link nobody reads does not grow without bound
                box.append(M.MAVLink_statustext_message(severity, text.encode()))

    # ------------------------------------------------------------------ per tick
    def plan(self, tick: int) -> tuple[int, float, float, float, float]:
        """Failsafes, then (kind, v, w, d1, d2) for integrating tick ``tick``."""
        if self.reboot_pending:
            self.reboot_now()
        self._failsafes()
        self.fence_tick()
        self.mission_tick()
        if not (self.armed and self.in_air):
            return FROZEN, 0.0, 0.0, 0.0, 0.0
        if self.multicopter:
            if self.velocity_controlled and self.epoch_tick is None:
                self.epoch_tick = tick
            return MULTICOPTER, 0.0, 0.0, 0.0, 0.0
        if self.velocity_controlled:
            if self.epoch_tick is None:
                self.epoch_tick = tick
            k = tick - self.epoch_tick if self.cfg.wind_epoch == "first_setpoint" else tick
            self.last_k = k
            d = self.wind.at(k)[0]
            return PLANT, self.cmd[0], self.cmd[1], float(d[0]), float(d[1])
        if self.translate_target() is not None:
            return RTL, 0.0, 0.0, 0.0, 0.0
        return HOLD, 0.0, 0.0, 0.0, 0.0
