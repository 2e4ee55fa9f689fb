"""The socket-free simulator: N autopilots, one batched plant, one clock.

Clock. The simulator free-runs at ``speed_factor`` x real time: a plain client (MAVSDK,
DroneKit, MAVProxy, a GCS) never stalls it, as ArduPilot's and PX4's SITLs never wait for an
API client. Lock-step is a contract a vehicle's client opts into (``VehicleConfig.lockstep``,
``clock = "lockstep"``, or PARAM_SET SIM_LOCKSTEP = 1); our agents do, through the launcher.
Only opted-in vehicles are ever *gated*; while any armed vehicle has a plain client the ticks
also keep at most the wall-clock pace (``paced()``), so both kinds can share one simulator.

Lock-step protocol (what an opted-in agent can rely on):

1. At tick n the simulator emits every vehicle's due telemetry (``telemetry()``);
   LOCAL_POSITION_NED and ATTITUDE carry ``time_boot_ms = round(n·T·1000)`` and the pose
   *before* tick n's command is applied.
2. An opted-in vehicle that is armed, airborne and under velocity control (ArduCopter GUIDED with
   velocity setpoints, PX4 OFFBOARD) is *gated*: it must send a SET_POSITION_TARGET_LOCAL_NED
   stamped with that same time_boot_ms. A setpoint with another stamp still updates the
   command but does not release the tick (counted as ``sp_stale_stamp``); once the tick is
   answered, setpoints with another stamp are dropped (``sp_late_stale``) until it advances.
3. When every gated vehicle has answered (``released()``), ``advance()`` integrates one
   period T with ``swarm_common.vehicle.step`` (tick n's command, tick n's wind) for all vehicles
   at once and moves to n+1. The clock (``sitl_sim.clock``: the UDP SITL's and the in-process
   world's) calls ``advance(timed_out=True)`` after ``lockstep_timeout_s`` of wall time instead
   (counted); a vehicle that misses ``lockstep_drop_after`` consecutive ticks is no longer
   waited for until it sends again.
4. With no gated vehicle (setup: arming, takeoff climb) the clock advances at wall-clock
   pace, so setup flows behave as in real time.
5. Start barrier (``start_barrier_s``, optional): at that tick every opted-in vehicle is gated, whatever
   its mode, and the clock waits (up to ``start_barrier_timeout_s`` of wall time, counted as
   ``barrier_timeouts``) until each has sent a setpoint stamped for it. A swarm whose agents
   all begin velocity control at that tick therefore starts in the same tick, with the same
   wind index, however long each took to set up: the launched run is deterministic.

Plant semantics per tick, unicycle frame: under velocity control u = command, d = wind_i(k)
with k = n − (tick of the first velocity-controlled step) (``wind_epoch = "first_setpoint"``)
or k = n (``"boot"``). Hovering in any other mode holds position (u = 0, d = 0: the position
controller rejects the wind); disarmed or landed vehicles do not move at all; RTL and mission
legs translate straight to their target. Multicopter frame: every airborne vehicle is stepped
by ``swarm_common.multicopter.step`` (the reference simulation's plant) from the velocity its
autopilot wants (``SimVehicle.mc_desired``), with the wind as air velocity (``mc_wind``: index
k as above; still air before the first velocity-controlled tick under "first_setpoint").
Altitude is outside the paper's model and handled per vehicle.
"""

from __future__ import annotations

import math
import sys
import time
from collections import Counter
from pathlib import Path
from typing import cast

import numpy as np

from sitl_sim.autopilot import FROZEN, MULTICOPTER, PLANT, RTL, SimVehicle
from sitl_sim.config import SitlConfig
from sitl_sim.gate import GateTracker as GateTracker  # re-exported: sitl_sim.core.GateTracker
from sitl_sim.gate import LockstepGate
from sitl_sim.logs import LOG_FLUSH_S, LinkTlogs, PlantLog
from sitl_sim.mav import Channel, stamp_ms, stamp_us
from swarm_common.model import wrap_angle
from swarm_common.multicopter import MulticopterParams, MulticopterState
from swarm_common.multicopter import step as mc_step
from swarm_common.vehicle import VehicleState, initial_state, step


def _log_paths(d: Path, life: int, vehicles) -> list[Path]:
    """[plant log, one .tlog per vehicle (API link), one per vehicle (GCS link)] of the
    simulator's ``life``-th start in ``d``."""
    sfx = "" if life == 0 else f".{life}"
    return [
        d / f"plant{sfx}.csv",
        *(d / f"vehicle{v.sysid}{sfx}.tlog" for v in vehicles),
        *(d / f"gcs_vehicle{v.sysid}{sfx}.tlog" for v in vehicles),
    ]


class SitlCore(LockstepGate):
    """All vehicles and the clock, below the sockets. Tests drive it directly.

    The lock-step gate's questions (``released()``, ``paced()``, ``waiting()``, the start
    barrier) are the mixin ``LockstepGate``'s (sitl_sim.gate)."""

    def __init__(self, config: SitlConfig) -> None:
        self.cfg = config
        self.dt_s = float(config.dt_s)
        self.tick = 0
        self.t_us = 0
        self.stamp_ms = 0
        start = config.start_unix_s if config.start_unix_s is not None else time.time()
        self.start_unix_us = round(start * 1e6)
        poses = np.array([v.pose for v in config.vehicles], dtype=float)
        self.state: VehicleState = initial_state(poses)
        self.last_increment = np.zeros_like(self.state.pose)
        self._ned_tick = -1  # the tick ned() was computed for
        self._ned: list[tuple[float, float, float]] = []
        self._ned_vel: list[tuple[float, float, float]] = []
        self.vehicles = [SimVehicle(i, v, config, self) for i, v in enumerate(config.vehicles)]
        self.counters: Counter = Counter()
        self.barrier_tick = (
            None if config.start_barrier_s is None else round(config.start_barrier_s / self.dt_s)
        )
        self.gcs_channel = Channel(
            0, 0, config.signing_key, config.signing_allow_unsigned, link_id=2
        )
        limits = [v.limits for v in config.vehicles]
        self._limit_groups = (
            None
            if all(lim == limits[0] for lim in limits)
            else {lim: np.array([i for i, x in enumerate(limits) if x == lim]) for lim in limits}
        )
        self._limits = limits[0]
        self._plant_log: PlantLog | None = None
        self._tlogs: list[LinkTlogs] = []
        self._next_log_flush = 0.0  # time.monotonic() of the next timed log write
        if config.log_dir:
            self.open_logs(config.log_dir)

    # ------------------------------------------------------------------ logs
    def open_logs(self, log_dir: str | Path) -> None:
        d = Path(log_dir)
        d.mkdir(parents=True, exist_ok=True)
        clock = self.sim_unix_us if self.cfg.tlog_timestamps == "sim" else None
        # a restarted simulator never overwrites the logs of the previous one: its files get
        # the first free suffix (plant.csv, plant.1.csv, ...; vehicle2.tlog, vehicle2.1.tlog)
        life = 0
        while any(p.exists() for p in _log_paths(d, life, self.vehicles)):
            life += 1
        self.life = life
        paths = _log_paths(d, life, self.vehicles)
        n = len(self.vehicles)
        plant, api, gcs = paths[0], paths[1 : 1 + n], paths[1 + n :]
        for v, a, g in zip(self.vehicles, api, gcs, strict=True):
            links = {"api": a, "gcs": g} if self.cfg.gcs_enabled else {"api": a}
            v.tlog = LinkTlogs(links, clock)
            self._tlogs.append(v.tlog)
        self._plant_log = PlantLog(plant)

    def sim_unix_us(self) -> int:
        return self.start_unix_us + self.t_us

    def flush_logs(self) -> None:
        """Write the buffered log records now (the clock also calls this when it waits)."""
        for t in self._tlogs:
            t.flush()
        if self._plant_log is not None:
            self._plant_log.flush()
        self._next_log_flush = time.monotonic() + LOG_FLUSH_S

    def after_emit(self) -> None:
        """Work the tick's telemetry need not wait for, done once it is sent (the plant log's
        formatting): in lock-step the agents are computing meanwhile."""
        if self._plant_log is not None:
            self._plant_log.format_pending()

    def close(self) -> None:
        for t in self._tlogs:
            t.close()
        if self._plant_log is not None:
            self._plant_log.close()

    # ------------------------------------------------------------------ input
    def handle(self, index: int, data: bytes, link: str = "api") -> list[bytes]:
        """A datagram for vehicle ``index`` on its own link -> replies for that link."""
        return self.vehicles[index].handle(data, link)

    def handle_gcs(self, data: bytes) -> list[bytes]:
        """A datagram on the shared GCS link, routed by target_system (0 = every vehicle)."""
        res = self.gcs_channel.parse(data)
        for reason, n in res.dropped.items():
            self.counters[f"gcs_rx_{reason}"] += n
        out: list[bytes] = []
        n_veh = len(self.vehicles)
        raws = res.raws or [None] * len(res.messages)  # frames of fast-path messages
        for m, raw in zip(res.messages, raws, strict=True):
            tgt = getattr(m, "target_system", 0) or 0
            if tgt == 0:
                for v in self.vehicles:
                    out.extend(v.handle_message(m, "gcs", raw))
            elif 1 <= tgt <= n_veh:
                out.extend(self.vehicles[tgt - 1].handle_message(m, "gcs", raw))
            else:
                self.counters["gcs_rx_wrong_target"] += 1
        return out

    # ------------------------------------------------------------------ output
    def telemetry(self) -> tuple[list[list[bytes]], list[bytes]]:
        """(per-vehicle API frames, GCS frames) due at the current tick."""
        api = [v.telemetry("api") for v in self.vehicles]
        gcs: list[bytes] = []
        if self.cfg.gcs_enabled:
            for v in self.vehicles:
                gcs.extend(v.telemetry("gcs"))
        return api, gcs

    def ned(self) -> tuple[list[tuple[float, float, float]], list[tuple[float, float, float]]]:
        """Every vehicle's (north, east, yaw) and (v_north, v_east, yaw rate) of the current
        tick, NED (m, rad cw from north, wrapped; m/s, rad/s): the pose's ``paper_to_ned``
        and the true increment of the last step / T, computed once per tick for the whole
        fleet (the same operations as ``swarm_common.frames.paper_to_ned``, elementwise)."""
        if self._ned_tick != self.tick:
            pose = self.state.pose
            yaw = wrap_angle(math.pi / 2.0 - pose[:, 2])
            self._ned = list(
                zip(pose[:, 1].tolist(), pose[:, 0].tolist(), yaw.tolist(), strict=True)
            )
            inc = self.last_increment / self.dt_s
            self._ned_vel = list(
                zip(inc[:, 1].tolist(), inc[:, 0].tolist(), (-inc[:, 2]).tolist(), strict=True)
            )
            self._ned_tick = self.tick
        return self._ned, self._ned_vel

    # ------------------------------------------------------------------ clock
    def advance(self, timed_out: bool = False) -> None:
        """Integrate tick n (command and wind of tick n) and move to n + 1."""
        n = self.tick
        if timed_out and self.at_barrier():
            self.counters["barrier_timeouts"] += 1
            late = ", ".join(
                f"vehicle {v.index} ({v.mode}, {'armed' if v.armed else 'disarmed'}, "
                f"alt {v.alt_m:.2f} m)"
                for v in self.vehicles
                if v.lockstep and v.answered_tick != n
            )
            print(
                f"sitl-sim: start barrier at t = {n * self.dt_s:g} s timed out waiting for {late}",
                file=sys.stderr,
                flush=True,
            )
        elif timed_out:
            self.counters["lockstep_timeouts"] += 1
            drop_after = self.cfg.lockstep_drop_after
            for v in self.vehicles:
                if v.gated and v.answered_tick != n:
                    v.misses += 1
                    v.counters["lockstep_missed"] += 1
                    if drop_after and v.misses >= drop_after:
                        v.dropped = True
                        v.counters["lockstep_dropped"] += 1
        plans = [v.plan(n) for v in self.vehicles]
        u = np.empty((len(plans), 2))
        d = np.empty((len(plans), 2))
        for i, p in enumerate(plans):
            u[i] = p[1:3]
            d[i] = p[3:5]
        old = self.state
        if self._limit_groups is None:
            new = step(old, u, d, self.dt_s, self._limits)
            pose, vel = new.pose, np.array(new.vel, dtype=float)
        else:
            pose = old.pose.copy()
            vel = old.vel.copy()
            for lim, idx in self._limit_groups.items():
                part = VehicleState(old.pose[idx], old.vel[idx])
                sub = step(part, u[idx], d[idx], self.dt_s, lim)
                pose[idx] = sub.pose
                vel[idx] = sub.vel
        mc_rows: list[int] = []
        for i, p in enumerate(plans):
            kind = p[0]
            veh = self.vehicles[i]
            veh.flown = (p[1], p[2], veh.cmd_climb) if kind == PLANT else None
            if kind == FROZEN:
                pose[i] = old.pose[i]
                vel[i] = 0.0
            elif kind == RTL:
                x, y = self.vehicles[i].rtl_step(old.pose[i, 0], old.pose[i, 1], self.dt_s)
                pose[i, 0] = x
                pose[i, 1] = y
                pose[i, 2] = old.pose[i, 2]
                vel[i] = 0.0
            elif kind == MULTICOPTER and veh.rigid_body_frame:  # frame "rotorpy"
                pose[i], fwd = veh.rigid_body_advance(self.dt_s, n)
                vel[i] = (fwd, (pose[i, 2] - old.pose[i, 2]) / self.dt_s)
                d[i] = veh.mc_wind(n)
            elif kind == MULTICOPTER:
                mc_rows.append(i)
        if mc_rows:
            self._mc_advance(mc_rows, n, old, pose, vel, d)
        if self._plant_log is not None:
            self._log_rows(n, old, u, vel, d)
        self.last_increment = pose - old.pose
        self.state = VehicleState(pose=pose, vel=vel)
        self._ned_tick = -1
        for v in self.vehicles:
            v.update_altitude(self.dt_s)
        if (
            self._tlogs or self._plant_log is not None
        ) and time.monotonic() >= self._next_log_flush:
            self.flush_logs()
        self.tick = n + 1
        self.t_us = stamp_us(self.tick, self.dt_s)
        self.stamp_ms = stamp_ms(self.tick, self.dt_s)
        self.counters["ticks"] += 1

    def _mc_advance(
        self,
        rows: list[int],
        n: int,
        old: VehicleState,
        pose: np.ndarray,
        vel: np.ndarray,
        d: np.ndarray,
    ) -> None:
        """Multicopter vehicles ``rows``: one ``swarm_common.multicopter.step`` per kind of
        vehicle (the reference simulation's plant) from each one's desired velocity, yaw rate
        and air velocity; fills their pose, (forward speed, yaw rate) and wind (d) rows."""
        groups: dict[MulticopterParams, list[int]] = {}
        for i in rows:
            groups.setdefault(self.vehicles[i].plant_limits()[1], []).append(i)  # live
        for prm, idx in groups.items():
            vehs = [self.vehicles[i] for i in idx]
            want = [v.mc_desired() for v in vehs]
            wind = np.array([v.mc_wind(n) for v in vehs])
            st = MulticopterState(
                pose=old.pose[idx],
                vel=np.array([v.mc_vel for v in vehs]),
                acc=np.array([v.mc_acc for v in vehs]),
            )
            new = mc_step(st, np.array([x[0] for x in want]), np.array([x[1] for x in want]),
                          wind, self.dt_s, prm)  # fmt: skip
            th = new.pose[:, 2]
            pose[idx] = new.pose
            vel[idx, 0] = new.vel[:, 0] * np.cos(th) + new.vel[:, 1] * np.sin(th)
            vel[idx, 1] = (th - old.pose[idx, 2]) / self.dt_s
            d[idx] = wind
            for v, mv, ma in zip(vehs, new.vel.tolist(), new.acc.tolist(), strict=True):
                v.mc_vel, v.mc_acc = tuple(mv), tuple(ma)

    def _log_rows(
        self, n: int, old: VehicleState, u: np.ndarray, vel: np.ndarray, d: np.ndarray
    ) -> None:
        t_s = n * self.dt_s
        # one tolist() per array (numpy scalar indexing per field cost µs per vehicle)
        rows = [
            (n, t_s, v.index, v.sysid, v.mode, v.armed, *p, v.alt_m, *ui, *vi, *di,
             v.last_k if v.velocity_controlled else -1)
            for v, p, ui, vi, di in zip(
                self.vehicles, old.pose.tolist(), u.tolist(), vel.tolist(), d.tolist(),
                strict=True,
            )
        ]  # fmt: skip
        cast(PlantLog, self._plant_log).write_rows(rows, flush=False)  # called when it is open

    # ------------------------------------------------------------------ stats
    def stats(self) -> dict:
        """Fleet counters plus every vehicle's counters, for reports and tests."""
        return {
            "tick": self.tick,
            "fleet": dict(self.counters),
            "vehicles": [dict(v.counters) for v in self.vehicles],
        }
